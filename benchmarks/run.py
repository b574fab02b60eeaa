"""``make bench``: case 7.2 over the same batch, three ways, side by side in one process.

    python benchmarks/run.py [--batch 8192] [--out out/bench] [--force]

1. ara-jax's sweep, as ``ara-jax sweep`` runs it: ``run_sweep`` of a grid over
   ``plant.payload_mass`` with every other setting at its default (``sim.precision``, the chunk
   size, the group kernel, threads);
2. NumPy with the batch last (numpy_batch_last.py), one core;
3. a compiled scalar loop, Numba ``@njit(fastmath=True)`` with ``prange`` over trajectories
   (numba_loop.py), on one thread and on every core.

Throughput is trajectory-steps/s taken as the slope between two horizons, so that start-up,
compilation and per-call costs cancel: B x (steps(T2) - steps(T1)) / (wall(T2) - wall(T1)),
best of ``--repeat`` runs at each horizon. Every path's rms_error is checked against the
others' on the batch (float32 agreement: a few 1e-5 relative at most).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(1, str(HERE.parent))

import jax  # noqa: E402
from case72 import DT  # noqa: E402
from machine import cpu_model  # noqa: E402

jax.config.update("jax_enable_x64", True)  # a program of its own: float64 as the command runs


def sweep_config(B: int, t_final: float) -> dict:
    """The raw config ``ara-jax sweep`` would read for this batch: defaults everywhere, a grid
    of B payloads from 0 to 2 kg, the horizon ``t_final``, nothing saved along the way."""
    return {
        "sim": {"t_final": t_final, "save_dt": t_final, "settle_time": 0.0},
        "sweep": {
            "mode": "grid",
            "axes": {"plant.payload_mass": {"start": 0.0, "stop": 2.0, "num": B}},
        },
    }


def ara_jax_sweep(B: int, t_final: float, threads: int | None = None):
    """(rms_error (B, 2), wall_s) of one warm run_sweep (its program compiled by a first run);
    ``threads`` as ``ara-jax sweep --threads`` (default: one per CPU)."""
    from ara_jax.app.sweep import run_sweep
    from ara_jax.config.schema import resolve
    from ara_jax.config.sweep import parse_sweep

    raw = sweep_config(B, t_final)
    cfg = resolve(raw)
    spec = parse_sweep(raw, cfg)
    run_sweep(cfg, spec, None, progress=False, threads=threads)  # compiles
    t0 = time.perf_counter()
    res = run_sweep(cfg, spec, None, progress=False, threads=threads)
    return res.metrics["rms_error"], time.perf_counter() - t0


def slope(fn, B: int, horizons, repeat: int):
    """Trajectory-steps/s between two horizons, best wall of ``repeat`` at each; and the rms
    error at the longer horizon."""
    walls, rms = [], None
    for T in horizons:
        best = np.inf
        for _ in range(repeat):
            rms, w = fn(B, T)
            best = min(best, w)
        walls.append(best)
    steps = [round(T / DT) for T in horizons]
    return B * (steps[1] - steps[0]) / (walls[1] - walls[0]), rms, walls


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=8192, help="scenarios (default 8192)")
    ap.add_argument("--repeat", type=int, default=2, help="runs per horizon, best taken")
    ap.add_argument("--out", default="out/bench", help="folder for bench.json and bench.md")
    ap.add_argument("--force", action="store_true", help="reuse --out even if not ours")
    args = ap.parse_args(argv)

    # As the `ara-jax` command starts its process: XLA's small-loop option, before JAX starts.
    from ara_jax.app._xla import configure_process

    small_loops = configure_process(os.environ)
    import jax
    import numba_loop
    import numpy_batch_last

    from ara_jax.io.files import atomic_write_text, prepare_out_dir, write_json

    if args.batch < 2 or args.repeat < 1:
        print(
            "ara-jax: error: bench: --batch: expected an integer >= 2 and --repeat >= 1",
            file=sys.stderr,
        )
        return 2
    from ara_jax._errors import AraError

    try:
        out = prepare_out_dir(args.out, force=args.force)
    except AraError as e:  # --out unusable: one line, as the CLI says it
        print(f"ara-jax: error: {e}", file=sys.stderr)
        return 2
    B = args.batch
    rows = {}
    print(f"CPU: {cpu_model()}, {os.cpu_count()} cores; jax {jax.__version__}; B = {B}")
    print(f"XLA_FLAGS: {os.environ.get('XLA_FLAGS', '')!r}")
    print("ara-jax sweep (defaults) ...", flush=True)
    rows["ara-jax sweep (defaults)"] = slope(ara_jax_sweep, B, (0.2, 0.6), args.repeat)
    print("ara-jax sweep, --threads 1 ...", flush=True)
    rows["ara-jax sweep, --threads 1"] = slope(
        lambda b, t: ara_jax_sweep(b, t, threads=1), B, (0.2, 0.6), args.repeat
    )
    print("NumPy, batch last, one core ...", flush=True)
    rows["NumPy, batch last (one core)"] = slope(numpy_batch_last.simulate, B, (0.1, 0.3), 1)
    for threads in (1, os.cpu_count()):
        name = f"Numba njit(fastmath), prange ({threads} thread{'s' * (threads > 1)})"
        print(f"{name} ...", flush=True)
        rows[name] = slope(
            lambda b, t, n=threads: numba_loop.simulate(b, t, threads=n),
            B,
            (0.2, 0.6),
            args.repeat,
        )
    ours = rows["ara-jax sweep (defaults)"][1]
    ref = rows["NumPy, batch last (one core)"][1]
    numba_ref = rows["Numba njit(fastmath), prange (1 thread)"][1]
    # The NumPy rows ran a shorter horizon: compare the two longer-horizon paths with each
    # other, and NumPy with Numba at NumPy's horizon.
    agree = {
        "ara-jax vs Numba (0.6 s)": float(np.max(np.abs(ours / numba_ref - 1))),
        "NumPy vs Numba (0.3 s)": float(
            np.max(np.abs(ref / numba_loop.simulate(B, 0.3, threads=None)[0] - 1))
        ),
    }
    base = rows["NumPy, batch last (one core)"][0]
    one = rows["Numba njit(fastmath), prange (1 thread)"][0]
    lines = [
        f"CPU: {cpu_model()}, {os.cpu_count()} cores; jax {jax.__version__}; "
        f"case 7.2, Heun, dt = {DT:g}, B = {B}",
        f"XLA small-loop option: {'on' if small_loops else 'off'} "
        f"(XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r})",
        "",
        "| implementation | trajectory-steps/s | vs NumPy (batch last) | vs Numba (1 thread) |",
        "|---|---|---|---|",
    ]
    for name, (rate, _, _) in rows.items():
        lines.append(f"| {name} | {rate:.3g} | {rate / base:.2f} | {rate / one:.2f} |")
    lines += [
        "",
        "Agreement, max relative difference of rms_error: "
        + ", ".join(f"{k} {v:.1e}" for k, v in agree.items()),
    ]
    md = "\n".join(lines) + "\n"
    report = {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "jax": jax.__version__,
        "batch": B,
        "dt": DT,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "rows": {k: {"steps_per_s": v[0], "walls_s": v[2]} for k, v in rows.items()},
        "agreement": agree,
    }
    write_json(out / "bench.json", report)
    atomic_write_text(out / "bench.md", md)
    print(md)
    print(json.dumps(agree))
    return 0


if __name__ == "__main__":
    sys.exit(main())
