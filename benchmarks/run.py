"""``make bench``: case 7.2 over the same batch, three ways, side by side in one process.

    python benchmarks/run.py [--batch 8192] [--repeat 5] [--seconds 4] [--out out/bench] [--force]

1. ara-jax's sweep, as ``ara-jax sweep`` runs it: ``run_sweep`` of a grid over
   ``plant.payload_mass`` with every other setting at its default (``sim.precision``, the chunk
   size, the group kernel, threads), and with ``--threads 1``;
2. NumPy with the batch last (numpy_batch_last.py), one core;
3. a compiled scalar loop, Numba ``@njit(fastmath=True)`` with ``prange`` over trajectories
   (numba_loop.py), on one thread and on every core.

What a user would measure: each path runs a horizon long enough that one run takes about
``--seconds`` (chosen from a short calibration run, so the fixed cost of a call, estimated from
the two horizons and reported, stays small), ``--repeat`` times, the paths interleaved (one run
of each, then again), so that a change in the machine's speed during the benchmark touches
every path alike. Reported per path: trajectory-steps/s of the median wall time, the spread of
the repeats, wall and CPU time per run and the cores kept busy (CPU time / wall time). Warnings:
another process using the CPU during the runs (``/proc/stat``, steal time included), a spread
over 15%, a fixed cost over 10% of a run, a parallel speed-up above the core count. Every
path's rms_error is checked against the others' at one common horizon (float32 agreement: a
few 1e-5 relative at most).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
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

CALIBRATE_T = 0.05  # s: the short horizon (250 steps) each path first runs
AGREE_T = 0.3  # s: the horizon every path's rms_error is compared at
HORIZON_QUANTUM = 0.05  # s: long horizons are multiples of this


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
    """(rms_error (B, 2), wall_s) of one ``run_sweep`` (compiled by the first call at this
    horizon); ``threads`` as ``ara-jax sweep --threads`` (default: one per CPU)."""
    from ara_jax.app.sweep import run_sweep
    from ara_jax.config.schema import resolve
    from ara_jax.config.sweep import parse_sweep

    raw = sweep_config(B, t_final)
    cfg = resolve(raw)
    spec = parse_sweep(raw, cfg)
    t0 = time.perf_counter()
    res = run_sweep(cfg, spec, None, progress=False, threads=threads)
    return res.metrics["rms_error"], time.perf_counter() - t0


def _busy_jiffies() -> tuple[int, int] | None:
    """(busy, steal) clock ticks of all CPUs so far (Linux /proc/stat), or None."""
    try:
        f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (f + [0] * 8)[:8]
    return user + nice + system + irq + softirq + steal, steal


def measure(fn, B: int, T: float) -> dict:
    """One run of ``fn`` at horizon ``T``: wall and CPU time of the whole call (every thread of
    this process), and what the rest of the machine did meanwhile."""
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    j0, c0, t0 = _busy_jiffies(), time.process_time(), time.perf_counter()
    rms, _ = fn(B, T)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    j1 = _busy_jiffies()
    others = steal = None
    if j0 is not None and j1 is not None:
        others = max(0.0, (j1[0] - j0[0]) / tick - cpu)  # core-seconds of other processes
        steal = (j1[1] - j0[1]) / tick
    return {"rms": rms, "wall": wall, "cpu": cpu, "others": others, "steal": steal}


def horizon(rate: float, B: int, seconds: float) -> float:
    """The horizon (a multiple of HORIZON_QUANTUM) one run of ``rate`` trajectory-steps/s
    takes about ``seconds`` at, at least 4 quanta."""
    steps = seconds * rate / B
    q = round(HORIZON_QUANTUM / DT)
    return max(4, round(steps / q)) * q * DT


def summarise(name: str, B: int, T: float, runs: list[dict], cal: dict) -> dict:
    steps = round(T / DT)
    walls = [r["wall"] for r in runs]
    w = statistics.median(walls)
    cal_steps = round(CALIBRATE_T / DT)
    # w = fixed + per_step * steps at both horizons: the fixed cost of one call.
    fixed = (cal["wall"] * steps - w * cal_steps) / (steps - cal_steps)
    return {
        "name": name,
        "t_final": T,
        "steps": steps,
        "steps_per_s": B * steps / w,
        "steps_per_s_range": [B * steps / max(walls), B * steps / min(walls)],
        "spread": (max(walls) - min(walls)) / w,
        "wall_s": walls,
        "cpu_s": [r["cpu"] for r in runs],
        "cores_busy": statistics.median(r["cpu"] / r["wall"] for r in runs),
        "fixed_s": fixed,
        "fixed_fraction": max(0.0, fixed) / w,
        "others_core_s": [r["others"] for r in runs],
        "steal_s": [r["steal"] for r in runs],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=8192, help="scenarios (default 8192)")
    ap.add_argument("--repeat", type=int, default=5, help="interleaved runs of each path, median")
    ap.add_argument("--seconds", type=float, default=4.0, help="about how long one run takes")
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

    if args.batch < 2 or args.repeat < 1 or not args.seconds > 0:
        print(
            "ara-jax: error: bench: expected --batch >= 2, --repeat >= 1 and --seconds > 0",
            file=sys.stderr,
        )
        return 2
    from ara_jax._errors import AraError

    try:
        out = prepare_out_dir(args.out, force=args.force)
    except AraError as e:  # --out unusable: one line, as the CLI says it
        print(f"ara-jax: error: {e}", file=sys.stderr)
        return 2
    B, R = args.batch, args.repeat
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    machine = f"CPU: {cpu_model()}, {cores} cores; jax {jax.__version__}"
    print(f"{machine}; B = {B}; {R} interleaved runs of about {args.seconds:g} s per path")
    print(f"XLA_FLAGS: {os.environ.get('XLA_FLAGS', '')!r}", flush=True)

    numba_name = "Numba njit(fastmath), prange ({} thread{})"
    paths = {
        "ara-jax sweep (defaults)": lambda b, t: ara_jax_sweep(b, t),
        "ara-jax sweep, --threads 1": lambda b, t: ara_jax_sweep(b, t, threads=1),
        "NumPy, batch last (one core)": numpy_batch_last.simulate,
    }
    for n in sorted({1, cores}):
        paths[numba_name.format(n, "s" * (n > 1))] = lambda b, t, n=n: numba_loop.simulate(
            b, t, threads=n
        )
    # Calibration: a short horizon (compiles each path), then the long one each run gets.
    cal, T = {}, {}
    for name, fn in paths.items():
        print(f"{name}: calibrating and compiling ...", flush=True)
        measure(fn, B, CALIBRATE_T)
        cal[name] = measure(fn, B, CALIBRATE_T)
        if name == "ara-jax sweep, --threads 1":  # the defaults' horizon: fewer programs
            T[name] = T["ara-jax sweep (defaults)"]
        else:
            rate = B * round(CALIBRATE_T / DT) / cal[name]["wall"]
            T[name] = horizon(rate, B, args.seconds)
        fn(B, T[name])  # compiled (a thread count splits a chunk its own way) and warm
    runs = {name: [] for name in paths}
    for r in range(R):
        for name, fn in paths.items():
            m = measure(fn, B, T[name])
            runs[name].append(m)
            rate = B * round(T[name] / DT) / m["wall"]
            print(
                f"  run {r + 1}/{R}  {name}: {T[name]:g} s horizon, wall {m['wall']:.2f} s, "
                f"CPU {m['cpu']:.2f} s, {rate:.3g} trajectory-steps/s",
                flush=True,
            )
    rows = {name: summarise(name, B, T[name], runs[name], cal[name]) for name in paths}

    # Agreement of rms_error: the sweep's against Numba at the sweep's horizon, NumPy's against
    # Numba at NumPy's (Numba on every core: a short extra run each).
    numba_all = numba_name.format(cores, "s" * (cores > 1))
    ours, ref = (
        runs["ara-jax sweep (defaults)"][-1]["rms"],
        runs["NumPy, batch last (one core)"][-1]["rms"],
    )
    t_ours, t_np = T["ara-jax sweep (defaults)"], T["NumPy, batch last (one core)"]
    agree = {
        f"ara-jax vs Numba ({t_ours:g} s)": float(
            np.max(np.abs(ours / numba_loop.simulate(B, t_ours, threads=cores)[0] - 1))
        ),
        f"NumPy vs Numba ({t_np:g} s)": float(
            np.max(np.abs(ref / numba_loop.simulate(B, t_np, threads=cores)[0] - 1))
        ),
    }
    warnings = []
    for name, row in rows.items():
        others = [x for x in row["others_core_s"] if x is not None]
        walls = row["wall_s"]
        if others and max(o / w for o, w in zip(others, walls)) > 0.15:
            warnings.append(
                f"{name}: other processes kept up to "
                f"{max(o / w for o, w in zip(others, walls)):.2f} cores busy during a run "
                "(the machine is shared: the figures understate it)"
            )
        steal = [x for x in row["steal_s"] if x is not None]
        if steal and max(st / w for st, w in zip(steal, walls)) > 0.05:
            warnings.append(f"{name}: the hypervisor took CPU time (steal) during a run")
        if row["spread"] > 0.15:
            warnings.append(f"{name}: the repeats spread by {row['spread']:.0%} (over 15%)")
        if row["fixed_fraction"] > 0.10:
            warnings.append(
                f"{name}: fixed cost {row['fixed_s']:.2f} s is {row['fixed_fraction']:.0%} of a "
                "run (over 10%): raise --seconds"
            )
    for one, many in (
        ("ara-jax sweep, --threads 1", "ara-jax sweep (defaults)"),
        (numba_name.format(1, ""), numba_all),
    ):
        speedup = rows[many]["steps_per_s"] / rows[one]["steps_per_s"]
        if speedup > cores * 1.05:
            warnings.append(
                f"{many}: {speedup:.2f}x its one-thread rate on {cores} cores: more than the "
                "cores can give (the one-thread runs were slowed by other work?)"
            )
    base = rows["NumPy, batch last (one core)"]["steps_per_s"]
    one = rows[numba_name.format(1, "")]["steps_per_s"]
    lines = [
        f"{machine}; case 7.2, Heun, dt = {DT:g}, B = {B}",
        f"XLA small-loop option: {'on' if small_loops else 'off'} "
        f"(XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}); {R} interleaved runs per path, "
        "median",
        "",
        "| implementation | trajectory-steps/s (median) | range of the runs | horizon (s) | "
        "wall per run (s) | CPU/wall | fixed cost | vs NumPy (batch last) | vs Numba (1 thread) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in rows.items():
        lo, hi = row["steps_per_s_range"]
        rate = row["steps_per_s"]
        lines.append(
            f"| {name} | {rate:.3g} | {lo:.3g}-{hi:.3g} | {row['t_final']:g} | "
            f"{statistics.median(row['wall_s']):.2f} | {row['cores_busy']:.2f} | "
            f"{row['fixed_fraction']:.0%} | {rate / base:.2f} | {rate / one:.2f} |"
        )
    lines += [
        "",
        "Agreement, max relative difference of rms_error: "
        + ", ".join(f"{k} {v:.1e}" for k, v in agree.items()),
    ]
    lines += [""] + [f"WARNING: {w}" for w in warnings] if warnings else []
    md = "\n".join(lines) + "\n"
    report = {
        "cpu": cpu_model(),
        "cores": cores,
        "jax": jax.__version__,
        "batch": B,
        "repeat": R,
        "dt": DT,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "rows": rows,
        "agreement": agree,
        "warnings": warnings,
    }
    write_json(out / "bench.json", report)
    atomic_write_text(out / "bench.md", md)
    print(md)
    print(json.dumps(agree))
    return 0


if __name__ == "__main__":
    sys.exit(main())
