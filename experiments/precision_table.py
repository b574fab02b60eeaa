"""The precision table of docs/benchmarks.md: error against float64 and sweep throughput, for
each ``sim.precision``, in one run.

    python experiments/precision_table.py [--batch 4096] [--skip-errors]

Error: single runs of (a) the acceptance run, 10 s at dt = 1e-4 of a five-node RBF controller
(tanh signs) with RK4 (1e5 steps), and (b) the paper's case 7.2 (10 s, Heun, dt = 2e-4, exact
signs). For each: the largest difference of the tracking error e = q_d - q from float64's along
the saved trajectory (rad), and the largest relative difference of any metric of metrics.json.

Throughput: the sweep's chunk program (as ``ara-jax sweep`` runs it: the group kernel, the
command's XLA options, a payload axis batched and the other values shared) on
``--batch`` scenarios of case 7.2, timed at two horizons (0.2 s and 0.6 s) so that start-up
and compilation cancel: trajectory-steps/s = batch * extra steps / extra time, best of 3.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ara_jax.app._xla import configure_process  # noqa: E402

configure_process(os.environ)  # the XLA options the `ara-jax` command runs with
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from ara_jax.batch.run import make_chunk_runner  # noqa: E402
from ara_jax.config.build import accessor, build_scenario, params_from_config  # noqa: E402
from ara_jax.config.schema import resolve, sim_settings  # noqa: E402
from ara_jax.sim import METRIC_NAMES, simulate  # noqa: E402
from ara_jax.sim.params import cast  # noqa: E402
from benchmarks.machine import cpu_model  # noqa: E402

jax.config.update("jax_enable_x64", True)  # a program of its own: float64 as the command runs

PRECISIONS = ("float64", "compensated", "float32")
CASES = {
    "RBF 5 nodes, tanh signs, RK4, dt 1e-4, 10 s": {
        "sim": {"solver": "rk4", "dt": 1e-4, "t_final": 10.0},
        "controller": {"sign": "tanh", "rbf": {"centres": [-1.0, -0.5, 0.0, 0.5, 1.0]}},
        "disturbance": {"sign": "tanh"},
    },
    "case 7.2, Heun, dt 2e-4, 10 s": {"sim": {"t_final": 10.0}},
}


def _merge(raw, precision):
    raw = {k: dict(v) for k, v in raw.items()}
    raw.setdefault("sim", {})["precision"] = precision
    return raw


def errors():
    sim = jax.jit(simulate, static_argnums=(1, 2))
    rows = []
    for name, raw in CASES.items():
        outs = {}
        for p in PRECISIONS:
            cfg = resolve(_merge(raw, p))
            st = sim_settings(cfg)
            outs[p] = jax.block_until_ready(sim(build_scenario(cfg, st.dtype), st, True))
        ref = outs["float64"]
        e_ref = np.asarray(ref.trajectory.qd - ref.trajectory.q)
        for p in PRECISIONS[1:]:
            o = outs[p]
            e = np.asarray(o.trajectory.qd - o.trajectory.q, float)
            worst, where = 0.0, ""
            for m in METRIC_NAMES:
                a = np.asarray(getattr(o.metrics, m), float)
                b = np.asarray(getattr(ref.metrics, m))
                r = np.max(np.abs(a / b - 1))
                if r > worst:
                    worst, where = r, m
            rows.append((name, p, np.max(np.abs(e - e_ref)), worst, where))
    return rows


def throughput(batch: int):
    out = {}
    for p in PRECISIONS:
        walls = {}
        for T in (0.2, 0.6):
            cfg = resolve({"sim": {"t_final": T, "save_dt": T, "settle_time": 0.0, "precision": p}})
            st = sim_settings(cfg)
            # As a sweep over the payload runs it: the swept value batched, the rest shared.
            shared = cast(params_from_config(cfg), st.dtype)
            num = jnp.asarray(np.linspace(0.0, 2.0, batch)[:, None], st.dtype)
            fn = make_chunk_runner(((accessor("plant.payload_mass"),),), st, st.dtype)
            jax.block_until_ready(fn(num, shared))
            best = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                jax.block_until_ready(fn(num, shared))
                best = min(best, time.perf_counter() - t0)
            walls[T] = best
        steps = round(0.4 / 2e-4)
        out[p] = batch * steps / (walls[0.6] - walls[0.2])
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--skip-errors", action="store_true")
    ap.add_argument("--skip-throughput", action="store_true")
    args = ap.parse_args()
    print(f"CPU: {cpu_model()}, {os.cpu_count()} cores; jax {jax.__version__}")
    if not args.skip_errors:
        print(
            "\n| run | precision | max abs diff of e from float64 (rad) | worst metric rel. diff |"
        )
        print("|---|---|---|---|")
        for name, p, de, worst, where in errors():
            print(f"| {name} | {p} | {de:.2g} | {worst:.2g} ({where}) |")
    if args.skip_throughput:
        return
    tp = throughput(args.batch)
    print(f"\n| precision | sweep trajectory-steps/s ({args.batch} scenarios) | vs float32 |")
    print("|---|---|---|")
    for p in PRECISIONS:
        print(f"| {p} | {tp[p]:.3g} | {tp[p] / tp['float32']:.2f} |")


if __name__ == "__main__":
    main()
