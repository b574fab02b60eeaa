"""What ``ara-jax identify`` recovers, how sure it is, and what it costs (docs/identify.md).

Logs from MuJoCo (tests/mujoco_logs.py: the package's MJCF of Table 2's arm with a 0.5 kg
payload, link 2 of 1.2 kg, friction [2, 1] N m + [0.5, 0.3] N m s/rad; MuJoCo's Euler at 0.1 ms;
a PD loop about a multisine with a multisine torque on top, commanded at 1 kHz; encoder noise
1e-4 rad), fitted from the nominal config (payload 0.3 kg, links 1 kg, friction 1.5 and 0.2):

1. 20 seeds (excitation and noise drawn anew): each estimate's error, its standard error and
   ``z = (estimate - truth) / std_error``; the share within 2 and 3 standard errors.
2. The same arm with MuJoCo's own dry friction (``frictionloss``, a soft constraint, not the
   ``coulomb sgn(dq)`` law the model has): what a model error does to the estimates, the
   residual and its whiteness.
3. The cost: one forward pass of every segment, the Jacobian's blocks, the segments' starts, one
   Levenberg-Marquardt step, the fit's wall and CPU time; optax's Adam on the same residual
   for comparison (steps and time to the Levenberg-Marquardt cost).

    python experiments/identify_study.py [--seeds 20] [--out out/identify_study]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from mujoco_logs import TRUE, arm_log, overrides  # noqa: E402

NOMINAL = {**TRUE, "plant.payload_mass": 0.3, "plant.m": [1.0, 1.0],
           "disturbance.coulomb": [1.5, 1.5], "disturbance.viscous": [0.2, 0.2]}  # fmt: skip

KEYS = ["plant.payload_mass", "plant.m[1]", "disturbance.coulomb", "disturbance.viscous"]


def _truth(name):
    base, _, idx = name.partition("[")
    v = TRUE[base]
    return float(v[int(idx[:-1])] if idx else v)


def problem_of(log):
    import jax.numpy as jnp

    from ara_jax.app.identify import noise_std
    from ara_jax.config import load_config, params_from_config
    from ara_jax.config.identify import fit_tree, identify_params
    from ara_jax.sim.params import build
    from ara_jax.tune.identify import (
        Identification,
        cut_segments,
        friction_rate,
        stable_substeps,
    )

    cfg = load_config(None, overrides(NOMINAL))
    tree, _ = fit_tree(params_from_config(cfg), 5e-4)  # as the command fits
    params = identify_params(KEYS, cfg, tree)
    q = np.stack([log["q_1"], log["q_2"]], 1)
    dq = np.stack([log["dq_1"], log["dq_2"]], 1)
    tau = np.stack([log["tau_1"], log["tau_2"]], 1)
    # RK4 steps a sample as the command chooses them: room for the friction's stiffness.
    rate = friction_rate(build(tree, jnp.float64), q[::10])
    seg = cut_segments(
        log["t"], q, dq, tau, np.ones(len(q)), 100, stable_substeps(1.25 * rate, 1e-3)
    )
    return Identification(params, tree, seg, jnp.asarray(1.0 / noise_std(q)))


def fit_report(prob):
    import jax.numpy as jnp

    from ara_jax.tune.identify import covariance, solve

    t0, c0 = time.perf_counter(), time.process_time()
    fit = solve(prob)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    res = fit.residuals.reshape(prob.segments.n, prob.segments.length, 2) / np.asarray(prob.weights)
    rms = np.sqrt(np.mean(res**2, axis=(0, 1)))
    cov, _ = covariance(prob, fit, jnp.asarray(1.0 / rms))
    vals = prob.values(fit.theta)
    se = np.sqrt(np.diag(cov)) * vals  # every parameter here is fitted through its logarithm
    from ara_jax.tune.identify import whiteness

    lb = [w["ljung_box"] for w in whiteness(res)]
    rows = []
    for p, v, s in zip(prob.params, vals, se):
        tr = _truth(p.name)
        rows.append({"name": p.name, "truth": tr, "estimate": float(v), "std_error": float(s),
                     "error_pct": 100 * (v - tr) / tr, "z": float((v - tr) / s)})  # fmt: skip
    return {"rows": rows, "rms": rms.tolist(), "ljung_box": lb, "steps": fit.steps,
            "substeps": prob.segments.substeps,
            "wall_s": wall, "cpu_s": cpu, "cost": fit.costs[-1]}  # fmt: skip


def timings(prob):
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import optax

    from ara_jax.tune.identify import blocks_at, solve, solve_optimistix

    th, X0 = jnp.asarray(prob.theta0()), prob.segments.x0
    fwd = eqx.filter_jit(lambda p, a, b: p.residuals(a, b))

    def tm(f, n=20):
        jax.block_until_ready(f())
        t = time.perf_counter()
        for _ in range(n):
            jax.block_until_ready(f())
        return (time.perf_counter() - t) / n

    out = {
        "forward_s": tm(lambda: fwd(prob, th, X0)),
        "blocks_s": tm(lambda: blocks_at(prob, th, X0)),
    }
    marks = []
    t0 = time.perf_counter()
    fit = solve(prob, progress=lambda n, c: marks.append(time.perf_counter()))
    steps = np.diff([t0, *marks])[1:]
    out["lm"] = {"step_s": float(np.median(steps)), "steps": fit.steps, "cost": fit.costs[-1],
                 "wall_s": time.perf_counter() - t0}  # fmt: skip
    out["lm_step_over_forward"] = out["lm"]["step_s"] / out["forward_s"]
    out["blocks_over_forward"] = out["blocks_s"] / out["forward_s"]
    # optimistix's Levenberg-Marquardt on the same joint problem: a dense QR of the whole
    # (S 2L) x (P + 4 S) Jacobian at each step.
    t0 = time.perf_counter()
    ref = solve_optimistix(prob, max_steps=60)
    out["optimistix"] = {"wall_s": time.perf_counter() - t0, "steps": ref.steps,
                         "cost": ref.costs[-1], "converged": ref.converged}  # fmt: skip
    # optax's Adam on half the sum of squares of the same residual (theta and the starts), its
    # gradient by reverse mode, from the same start.
    loss = lambda y: 0.5 * jnp.sum(prob.residuals(*y) ** 2)  # noqa: E731
    vg = eqx.filter_jit(jax.value_and_grad(loss))
    for lr in (1e-3, 1e-2):
        opt = optax.adam(lr)
        y = (th, X0)
        state = opt.init(y)
        vg(y)  # compile
        t0, best, reached = time.perf_counter(), np.inf, None
        for k in range(1, 201):
            v, g = vg(y)
            best = min(best, float(v))
            if reached is None and v <= 1.01 * fit.costs[-1]:
                reached = (k, time.perf_counter() - t0)
            upd, state = opt.update(g, state)
            y = optax.apply_updates(y, upd)
        out[f"adam_{lr:g}"] = {
            "steps": 200,
            "wall_s": time.perf_counter() - t0,
            "best_cost": best,
            "reached_lm_cost_within_1pct": reached,
        }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", default="out/identify_study")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"machine": _machine()}
    prob0 = problem_of(arm_log(0, friction="applied"))
    doc["timing"] = timings(prob0)
    print(json.dumps(doc["timing"], indent=1), flush=True)
    soft = fit_report(problem_of(arm_log(0, friction="mujoco")))
    doc["frictionloss"] = soft
    print("frictionloss:", json.dumps(soft, indent=1), flush=True)
    seeds = []
    for seed in range(args.seeds):
        r = fit_report(problem_of(arm_log(seed, friction="applied")))
        seeds.append(r)
        zs = ", ".join(f"{row['z']:+.2f}" for row in r["rows"])
        print(f"seed {seed}: z {zs}; rms {r['rms']}; {r['steps']} steps {r['wall_s']:.1f} s",
              flush=True)  # fmt: skip
    doc["seeds"] = seeds
    z = np.array([[row["z"] for row in r["rows"]] for r in seeds])
    err = np.array([[row["error_pct"] for row in r["rows"]] for r in seeds])
    names = [row["name"] for row in seeds[0]["rows"]]
    doc["summary"] = {
        n: {"max_abs_error_pct": float(np.max(np.abs(err[:, i]))),
            "mean_error_pct": float(np.mean(err[:, i])),
            "max_abs_z": float(np.max(np.abs(z[:, i]))),
            "within_2se": float(np.mean(np.abs(z[:, i]) <= 2)),
            "within_3se": float(np.mean(np.abs(z[:, i]) <= 3)),
            "z_std": float(np.std(z[:, i]))}
        for i, n in enumerate(names)
    }  # fmt: skip
    doc["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    (out / "identify_study.json").write_text(json.dumps(doc, indent=1))
    print(json.dumps(doc["summary"], indent=1))


def _machine() -> str:
    import platform

    try:
        model = next(
            line.split(":", 1)[1].strip()
            for line in open("/proc/cpuinfo")
            if line.startswith("model name")
        )
    except (OSError, StopIteration):
        model = platform.processor()
    import os

    return f"{model}, {os.cpu_count()} cores"


if __name__ == "__main__":
    main()
