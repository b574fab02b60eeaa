"""``ara-jax bench``: the paper's 7.2 closed loop (Heun, dt = 2e-4) over B scenarios, three ways.

1. ara-jax's sweep path: per-trajectory scalar code, vmapped, in the lean fixed-step loop
   (:func:`ara_jax.sweeps.run.make_chunk_runner`).
2. A NumPy reference of the same equations vectorised over the batch, with a Python loop over
   steps (written here, independently, and checked to give the same metrics).
3. A plain ``jit(vmap(diffeqsolve))`` of straightforward matrix-style code (``jnp.linalg.solve``,
   einsum, diffrax's stock ``Heun`` with a constant step).

Throughput is trajectory-steps per second (B x steps / wall), compile time is reported apart.
The batch varies the payload from 0 to 2 kg so that every trajectory differs.
"""

from __future__ import annotations

import json
import platform
import time

import numpy as np

__all__ = ["numpy_reference", "plain_diffrax", "sweep_path", "run_bench_command"]

P_7_2 = np.array([2.9, 1.9, 1.3, 39.0 / 9.81, 42.0 / 9.81])
CENTRES = np.array([-1.3, -1.2, -0.6, 0.0, 0.6, 1.1, 1.6])
WIDTH, GAMMA = 14.0, (6.0, 13.0, 7.0)
KP, KI, KS, MU, COUL = 90.0, 90.0, 20.0, 3.0, 25.0
AMP, W_REF = np.array([0.2, 0.3]), np.pi
Q0 = np.array([0.1, 0.11])
G = 9.81


def payloads(B):
    return np.linspace(0.0, 2.0, B)


def _p_eff(mp, xp):
    # A payload at the end effector of 1 m links: p += mp [a1^2, a2^2, a1 a2, a1, a2].
    return xp.asarray(P_7_2)[None, :] + mp[:, None] * xp.ones(5)[None, :]


# --------------------------------------------------------------------------- 2. NumPy reference
def numpy_reference(
    B: int, t_final: float, dt: float = 2e-4, settle: float = 0.0, dtype=np.float32
):
    """Heun over the batch in NumPy; returns (rms_error (B, 2), rms_error_settled, wall_s)."""
    f = np.dtype(dtype).type
    p = _p_eff(payloads(B).astype(dtype), np).astype(dtype)
    c = CENTRES.astype(dtype)
    n_steps = int(round(t_final / dt))
    settle_step = int(round(settle / dt))
    y = {
        "q": np.broadcast_to(Q0.astype(dtype), (B, 2)).copy(),
        "dq": np.zeros((B, 2), dtype),
        "z": np.zeros((B, 2), dtype),
        "WM": np.zeros((B, 2, 2, 7), dtype),
        "WC": np.zeros((B, 2, 2, 7), dtype),
        "WG": np.zeros((B, 2, 7), dtype),
        "e2": np.zeros((B, 2), dtype),
    }
    inv2b2 = f(1.0 / (2.0 * WIDTH**2))

    def field(t, y):
        q, dq = y["q"], y["dq"]
        s, co = np.sin(f(W_REF * t)), np.cos(f(W_REF * t))
        qd = (AMP * s).astype(dtype)
        dqd = (AMP * W_REF * co).astype(dtype)
        ddqd = (-AMP * W_REF**2 * s).astype(dtype)
        e, de = qd - q, dqd - dq
        r = de + f(MU) * e
        dq_r = dqd + f(MU) * e
        ddq_r = ddqd + f(MU) * de
        dq_in = (q[:, 0:1] - c) ** 2 + (q[:, 1:2] - c) ** 2
        xM = np.exp(-dq_in * inv2b2)
        xC = np.exp(-(dq_in + (dq[:, 0:1] - c) ** 2 + (dq[:, 1:2] - c) ** 2) * inv2b2)
        Mh = np.sum(y["WM"] * xM[:, None, None, :], axis=-1)
        Ch = np.sum(y["WC"] * xC[:, None, None, :], axis=-1)
        Gh = np.sum(y["WG"] * xM[:, None, :], axis=-1)
        tau = (
            np.einsum("bkj,bj->bk", Mh, ddq_r)
            + np.einsum("bkj,bj->bk", Ch, dq_r)
            + Gh
            + f(KP) * r
            + f(KI) * y["z"]
            + f(KS) * np.sign(r)
        )
        dWM = (f(GAMMA[0]) * r)[:, :, None, None] * ddq_r[:, None, :, None] * xM[:, None, None, :]
        dWC = (f(GAMMA[1]) * r)[:, :, None, None] * dq_r[:, None, :, None] * xC[:, None, None, :]
        dWG = (f(GAMMA[2]) * r)[:, :, None] * xM[:, None, :]
        c2, s2 = np.cos(q[:, 1]), np.sin(q[:, 1])
        c1, c12 = np.cos(q[:, 0]), np.cos(q[:, 0] + q[:, 1])
        M11 = p[:, 0] + p[:, 1] + 2 * p[:, 2] * c2
        M12 = p[:, 1] + p[:, 2] * c2
        M22 = p[:, 1]
        h = p[:, 2] * s2
        Cdq1 = -h * dq[:, 1] * dq[:, 0] - h * (dq[:, 0] + dq[:, 1]) * dq[:, 1]
        Cdq2 = h * dq[:, 0] * dq[:, 0]
        G1 = f(G) * (p[:, 3] * c1 + p[:, 4] * c12)
        G2 = f(G) * p[:, 4] * c12
        b1 = tau[:, 0] - f(COUL) * np.sign(dq[:, 0]) - Cdq1 - G1
        b2 = tau[:, 1] - f(COUL) * np.sign(dq[:, 1]) - Cdq2 - G2
        det = M11 * M22 - M12 * M12
        ddq = np.stack([(M22 * b1 - M12 * b2) / det, (M11 * b2 - M12 * b1) / det], axis=1)
        return {"q": dq, "dq": ddq, "z": r, "WM": dWM, "WC": dWC, "WG": dWG, "e2": e * e}

    h = f(dt)
    e2_settle = np.zeros((B, 2), dtype)
    t0 = time.perf_counter()
    for n in range(n_steps):
        t = n * dt
        k1 = field(t, y)
        yp = {k: y[k] + h * k1[k] for k in y}
        k2 = field(t + dt, yp)
        y = {k: y[k] + f(0.5) * h * (k1[k] + k2[k]) for k in y}
        if n + 1 == settle_step:
            e2_settle = y["e2"].copy()
    wall = time.perf_counter() - t0
    T = n_steps * dt
    rms = np.sqrt(y["e2"] / T)
    rms_settled = np.sqrt(np.maximum(y["e2"] - e2_settle, 0) / (T - settle))
    return rms, rms_settled, wall


# --------------------------------------------------------------------------- 3. plain diffrax
def plain_diffrax(B: int, t_final: float, dt: float = 2e-4, dtype=None):
    """Straightforward matrix-style code in ``jit(vmap(diffeqsolve))`` with stock Heun.

    Returns (run function, args): ``run(mp) -> (e2 integral (B, 2))``.
    """
    import diffrax
    import jax
    import jax.numpy as jnp

    dtype = dtype or jnp.float32
    c = jnp.asarray(CENTRES, dtype)

    def rbf(x):
        return jnp.exp(-jnp.sum((x[:, None] - c[None, :]) ** 2, axis=0) / (2 * WIDTH**2))

    def vf(t, y, p):
        q, dq, z, WM, WC, WG, e2 = y
        qd = AMP * jnp.sin(W_REF * t)
        dqd = AMP * W_REF * jnp.cos(W_REF * t)
        ddqd = -AMP * W_REF**2 * jnp.sin(W_REF * t)
        e, de = qd - q, dqd - dq
        r = de + MU * e
        dq_r, ddq_r = dqd + MU * e, ddqd + MU * de
        xM, xC = rbf(q), rbf(jnp.concatenate([q, dq]))
        Mh = jnp.einsum("kjn,n->kj", WM, xM)
        Ch = jnp.einsum("kjn,n->kj", WC, xC)
        Gh = jnp.einsum("kn,n->k", WG, xM)
        tau = Mh @ ddq_r + Ch @ dq_r + Gh + KP * r + KI * z + KS * jnp.sign(r)
        c2, s2 = jnp.cos(q[1]), jnp.sin(q[1])
        M = jnp.array([[p[0] + p[1] + 2 * p[2] * c2, p[1] + p[2] * c2], [p[1] + p[2] * c2, p[1]]])
        h = -p[2] * s2
        C = jnp.array([[h * dq[1], h * (dq[0] + dq[1])], [-h * dq[0], 0.0]])
        Gv = G * jnp.array(
            [p[3] * jnp.cos(q[0]) + p[4] * jnp.cos(q[0] + q[1]), p[4] * jnp.cos(q[0] + q[1])]
        )
        ddq = jnp.linalg.solve(M, tau - COUL * jnp.sign(dq) - C @ dq - Gv)
        dWM = GAMMA[0] * jnp.einsum("k,j,n->kjn", r, ddq_r, xM)
        dWC = GAMMA[1] * jnp.einsum("k,j,n->kjn", r, dq_r, xC)
        dWG = GAMMA[2] * jnp.einsum("k,n->kn", r, xM)
        return (dq, ddq, r, dWM, dWC, dWG, e * e)

    n_steps = int(round(t_final / dt))

    def one(p):
        z2 = jnp.zeros(2, dtype)
        y0 = (
            jnp.asarray(Q0, dtype),
            z2,
            z2,
            jnp.zeros((2, 2, 7), dtype),
            jnp.zeros((2, 2, 7), dtype),
            jnp.zeros((2, 7), dtype),
            z2,
        )
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(vf),
            diffrax.Heun(),
            0.0,
            t_final,
            dt,
            y0,
            args=p,
            saveat=diffrax.SaveAt(t1=True),
            stepsize_controller=diffrax.ConstantStepSize(),
            max_steps=n_steps + 1,
        )
        return sol.ys[-1][-1]

    run = jax.jit(jax.vmap(one))
    p = jnp.asarray(_p_eff(jnp.asarray(payloads(B), dtype), jnp), dtype)
    return run, p


# --------------------------------------------------------------------------- 1. ara-jax
def sweep_path(B: int, t_final: float, settle: float = 0.0, x64: bool = False):
    """ara-jax's compiled chunk runner over B scenarios; returns (run, numeric batch, cfg)."""
    import jax.numpy as jnp

    from ..config.schema import resolve, sim_settings
    from ..runner import config_dtype
    from .run import _base_numeric, chunk_numeric, make_chunk_runner
    from .spec import axis_targets

    cfg = resolve(
        {"sim": {"t_final": t_final, "save_dt": t_final, "settle_time": settle, "x64": x64}}
    )
    dtype = config_dtype(cfg)
    targets = [axis_targets("plant.payload_mass", cfg)]
    static, base = _base_numeric(cfg, targets)
    numeric = chunk_numeric(base, targets, payloads(B)[:, None])
    numeric = {k: jnp.asarray(v, dtype) for k, v in numeric.items()}
    run = make_chunk_runner(static, sim_settings(cfg), dtype)
    return run, numeric, cfg


def _time_compiled(fn, *args):
    import jax

    t0 = time.perf_counter()
    compiled = (
        jax.jit(fn).lower(*args).compile()
        if not hasattr(fn, "lower")
        else fn.lower(*args).compile()
    )
    t_compile = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(*args))  # warm-up
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, time.perf_counter() - t0, t_compile


def machine() -> str:
    import os

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores visible"


def run_bench_command(args, progress=print) -> int:
    import jax

    from ..io.files import prepare_out_dir

    out = prepare_out_dir(args.out, force=getattr(args, "force", False))
    dt = 2e-4
    T = args.t_final
    n_steps = int(round(T / dt))
    batches = args.batch or [4096]
    report = {
        "machine": machine(),
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "dt": dt,
        "solver": "heun",
        "case": "paper 7.2 (adaptive RBF, lumped plant)",
        "comparison": [],
        "scaling": [],
    }

    # Agreement of the three paths on one small batch (same horizon).
    Ba, Ta = 64, min(T, 0.2)
    run, num, _ = sweep_path(Ba, Ta)
    ours = np.asarray(run(num).rms_error)
    ref, _, _ = numpy_reference(Ba, Ta, dt)
    prun, p = plain_diffrax(Ba, Ta, dt)
    plain = np.sqrt(np.asarray(prun(p)) / Ta)
    agree = {
        "numpy_max_rel_diff": float(np.max(np.abs(ref - ours) / np.abs(ours))),
        "plain_max_rel_diff": float(np.max(np.abs(plain - ours) / np.abs(ours))),
        "batch": Ba,
        "t_final": Ta,
    }
    report["agreement"] = agree
    progress(
        f"agreement on B={Ba}, {Ta:g} s: numpy {agree['numpy_max_rel_diff']:.2e}, "
        f"plain diffrax {agree['plain_max_rel_diff']:.2e} (max relative diff of rms_error)"
    )

    for B in batches:
        progress(f"B = {B}: ara-jax sweep path ({T:g} s = {n_steps} steps) ...")
        run, num, _ = sweep_path(B, T)
        _, wall, comp = _time_compiled(run, num)
        row = {
            "B": B,
            "t_final": T,
            "ara_jax_steps_per_s": B * n_steps / wall,
            "ara_jax_compile_s": comp,
        }
        Tn = min(T, 0.2)
        progress(f"B = {B}: NumPy reference ({Tn:g} s) ...")
        _, _, wn = numpy_reference(B, Tn, dt)
        row["numpy_steps_per_s"] = B * int(round(Tn / dt)) / wn
        row["numpy_t_final"] = Tn
        if not args.skip_plain:
            Tp = min(T, 0.05)
            progress(f"B = {B}: plain jit(vmap(diffeqsolve)) ({Tp:g} s) ...")
            prun, p = plain_diffrax(B, Tp, dt)
            _, wp, cp = _time_compiled(prun, p)
            row.update(
                plain_steps_per_s=B * int(round(Tp / dt)) / wp, plain_compile_s=cp, plain_t_final=Tp
            )
        row["ratio_vs_numpy"] = row["ara_jax_steps_per_s"] / row["numpy_steps_per_s"]
        if "plain_steps_per_s" in row:
            row["ratio_vs_plain"] = row["ara_jax_steps_per_s"] / row["plain_steps_per_s"]
        report["comparison"].append(row)
        progress(
            "  "
            + json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()})
        )

    def scaling(B, x64):
        run, num, _ = sweep_path(B, T, x64=x64)
        _, wall, comp = _time_compiled(run, num)
        dtype = "float64" if x64 else "float32"
        rate = B * n_steps / wall
        report["scaling"].append(
            {"B": B, "dtype": dtype, "steps_per_s": rate, "compile_s": comp, "wall_s": wall}
        )
        progress(f"{dtype} B = {B}: {rate:.3g} steps/s, compile {comp:.1f} s")

    for B in args.scaling or []:
        scaling(B, False)
    if args.x64:  # last: it switches JAX to x64 for the rest of the process
        for B in batches:
            scaling(B, True)

    from ..io.files import atomic_write_text, write_json

    write_json(out / "bench.json", report)
    md = bench_markdown(report)
    atomic_write_text(out / "bench.md", md)
    print(md)
    return 0


def bench_markdown(r: dict) -> str:
    lines = [
        f"Machine: {r['machine']}; jax {r['jax']}; devices {', '.join(r['devices'])}.",
        "",
        "| B | ara-jax (steps/s) | NumPy (steps/s) | plain diffrax (steps/s) | "
        "ara-jax / NumPy | ara-jax / plain | compile ara-jax (s) | compile plain (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in r["comparison"]:
        lines.append(
            f"| {row['B']} | {row['ara_jax_steps_per_s']:.3g} | {row['numpy_steps_per_s']:.3g} | "
            f"{row.get('plain_steps_per_s', float('nan')):.3g} | {row['ratio_vs_numpy']:.1f}x | "
            f"{row.get('ratio_vs_plain', float('nan')):.1f}x | {row['ara_jax_compile_s']:.1f} | "
            f"{row.get('plain_compile_s', float('nan')):.1f} |"
        )
    a = r["agreement"]
    lines += [
        "",
        f"Agreement (B = {a['batch']}, {a['t_final']:g} s): max relative difference of "
        f"rms_error, NumPy {a['numpy_max_rel_diff']:.1e}, plain diffrax "
        f"{a['plain_max_rel_diff']:.1e}.",
    ]
    if r["scaling"]:
        lines += ["", "| B | dtype | steps/s | compile (s) | wall (s) |", "|---|---|---|---|---|"]
        for s in r["scaling"]:
            lines.append(
                f"| {s['B']} | {s['dtype']} | {s['steps_per_s']:.3g} | "
                f"{s['compile_s']:.1f} | {s['wall_s']:.2f} |"
            )
    return "\n".join(lines) + "\n"
