"""The learned basis against the tuned Gaussian RBF (issue 26, docs/tuning.md#learned).

Both tuned controllers of the actuated, noisy problem
(``experiments/tuned/tune_actuated_cvar.json``: the first CMA-ES structure search's winner,
trained on 0-2 kg x 15-35 N m by the CVaR; ``experiments/tuned/tune_learned.json``: the MLP basis
trained by gradient, ``experiments/tune_learned.toml``) are evaluated side by side, with the
exact sign, 10 s, on two held-out grids of 1,000 scenarios each (payload x Coulomb x sensor
seed): the training range's (:data:`INSIDE`: 0.05-1.95 kg, 16-34 N m)
and one outside it (2-3 kg, 35-45 N m), at the default (compensated float32) precision and in
float64. Then the cost of one control step of each: the operation counts of its exported C and
the time of one ``ara_step`` call (``benchmarks/c_step.py``), and the sweep's time per
trajectory-step of each evaluation.

    python experiments/tune_learned.py [--learned FILE] [--gaussian FILE] [--out DIR]

Writes DIR/compare.json and prints the tables of docs/tuning.md#learned.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from ara_jax.app._xla import with_fast_loops

os.environ["XLA_FLAGS"] = with_fast_loops(os.environ.get("XLA_FLAGS", ""))  # as the CLI runs

from ara_jax.app.tuning import evaluate  # noqa: E402
from ara_jax.config.gains import apply_gains, load_gains  # noqa: E402
from ara_jax.config.load import load_raw  # noqa: E402
from ara_jax.config.schema import resolve  # noqa: E402
from ara_jax.config.sweep import parse_sweep  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _grid(payload: tuple[float, float], coulomb: tuple[float, float]) -> dict:
    """A held-out grid: 10 payloads x 10 Coulomb frictions x sensor seeds 101-110."""
    return {
        "mode": "grid",
        "axes": {
            "plant.payload_mass": {"start": payload[0], "stop": payload[1], "num": 10},
            "disturbance.coulomb": {"start": coulomb[0], "stop": coulomb[1], "num": 10},
            "sensor.seed": {"values": list(range(101, 111))},
        },
    }


#: The training range's held-out grid (the first version of tune_actuated.toml's, which the
#: comparison was made on; the study's own grid now spans its wider envelope).
INSIDE = _grid((0.05, 1.95), (16.0, 34.0))
#: The grid outside the training range (payloads 0-2 kg, Coulomb 15-35 N m): heavier payloads and
#: more friction than either controller saw.
OUTSIDE = _grid((2.0, 3.0), (35.0, 45.0))
JOINTS = ("rms_error_settled_median", "rms_error_settled_p95", "rms_error_settled_worst",
          "torque_variation_median")  # fmt: skip


def _config(toml: str, gains: Path, precision: str, sign: str | None = None) -> dict:
    """The evaluation config: the study's, its [tune] dropped, the tuned gains applied (their
    sign, unless ``sign``: the training's smooth sign and width), at ``precision``."""
    raw = load_raw(HERE / toml)
    tune = raw.pop("tune", {})
    raw = copy.deepcopy(apply_gains(raw, load_gains(gains)))
    if sign is not None:
        raw["controller"]["sign"] = sign
        raw["controller"]["sign_width"] = tune.get("train_sign_width", 0.05)
    raw.setdefault("sim", {})["precision"] = precision
    return resolve(raw)


def _c_cost(gains: Path) -> dict:
    """The exported C step's operation counts and measured time (benchmarks/c_step.py)."""
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "c_step.py"), str(gains)],
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    lines = out.strip().splitlines()
    return {"export": lines[0], "ns_per_step": float(lines[-1].split()[1]), "lines": lines}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--learned", default=str(HERE / "tuned" / "tune_learned.json"))
    ap.add_argument("--gaussian", default=str(HERE / "tuned" / "tune_actuated_cvar.json"))
    ap.add_argument("--out", default="out/tune_learned_compare")
    ap.add_argument("--precisions", default="compensated,float64")
    args = ap.parse_args(argv)
    grids = {"inside": INSIDE, "outside": OUTSIDE}
    # The learned basis is trained with the smooth sign (a gradient needs one) and evaluated
    # with the exact one, as the Gaussian is; the third row runs it with the sign it trained with.
    bases = {
        "gaussian": ("tune_actuated.toml", Path(args.gaussian), None),
        "mlp": ("tune_learned.toml", Path(args.learned), None),
        "mlp, tanh sign": ("tune_learned.toml", Path(args.learned), "tanh"),
    }
    rows = []
    for precision in args.precisions.split(","):
        for grid, table in grids.items():
            for basis, (toml, gains, sign) in bases.items():
                if sign is not None and precision == "float64":
                    continue  # the float64 rerun is of the two evaluated as they were tuned
                cfg = _config(toml, gains, precision, sign)
                sspec = parse_sweep({"sweep": copy.deepcopy(table)}, cfg, table=f"{grid} grid")
                t0 = time.perf_counter()
                m = evaluate(cfg, sspec)
                wall = time.perf_counter() - t0
                steps = m["scenarios"] * round(cfg["sim.t_final"] / cfg["sim.dt"])
                rows.append({"basis": basis, "grid": grid, "precision": precision,
                             "wall_s": wall, "ns_per_trajectory_step": 1e9 * wall / steps,
                             **m})  # fmt: skip
                med = m["rms_error_settled_median"]
                print(f"{precision:11s} {grid:7s} {basis:14s} median {med} diverged "
                      f"{m['diverged']}  ({wall:.0f} s)", flush=True)  # fmt: skip
    cost = {basis: _c_cost(gains) for basis, (_, gains, sign) in bases.items() if sign is None}
    for basis, c in cost.items():
        print(f"{basis}: {c['export']}; ara_step {c['ns_per_step']:.1f} ns", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.processor() or platform.machine(),
            "learned": args.learned, "gaussian": args.gaussian,
            "xla_flags": os.environ["XLA_FLAGS"]}  # fmt: skip
    doc = {"meta": meta, "rows": rows, "cost": cost}
    (out / "compare.json").write_text(json.dumps(doc, indent=2))
    print(_markdown(rows, cost))
    print(f"wrote {out / 'compare.json'}")
    return 0


def _fmt(v) -> str:
    return "-" if v is None else " / ".join(f"{x:.4g}" for x in v)


def _markdown(rows, cost) -> str:
    head = ("| grid | precision | basis | settled RMS median (rad, joint 1 / 2) | p95 | worst | "
            "torque variation median (N m/s) | diverged |")  # fmt: skip
    out = [head, "|" + "---|" * 8]
    for r in rows:
        out.append(f"| {r['grid']} | {r['precision']} | {r['basis']} | "
                   + " | ".join(_fmt(r[k]) for k in JOINTS) + f" | {r['diverged']} |")  # fmt: skip
    out += ["", "| basis | exported C | ara_step (ns) | sweep (ns per trajectory-step) |",
            "|---|---|---|---|"]  # fmt: skip
    for basis, c in cost.items():
        ns = [r["ns_per_trajectory_step"] for r in rows if r["basis"] == basis]
        out.append(f"| {basis} | {c['export']} | {c['ns_per_step']:.1f} | "
                   + " / ".join(f"{x:.0f}" for x in ns) + " |")  # fmt: skip
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
