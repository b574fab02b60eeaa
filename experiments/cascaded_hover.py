"""The cascaded flight controller (PX4's structure) beside the geometric one on the co-tuning
study (docs/free_flight.md §12):

    python experiments/cascaded_hover.py [--float64]

The study's held-out grid (experiments/coupled_hover.toml's ``[tune.holdout]``: 25 payloads
0-2.5 kg x 40 steady winds 0-12.5 N along earth x, each with a 3 N gust at 0.5 Hz; the heavy
robot, the paper's adaptive RBF arm on case 7.2's reference), float32, each flight kind

- with the paper's arm gains and its default flight gains, under the ``none`` and the
  ``static`` compensation (the static rows are the tuner's own "before" evaluation);
- with the arm's and its flight gains tuned together against the no-regret objective
  (experiments/tuned/coupled_hover.json, geometric; experiments/tuned/coupled_hover_cascaded.json,
  ``ara-jax tune experiments/coupled_hover_cascaded.toml``; their "after" evaluations).

Prints a markdown table; ``--float64`` reruns the cascaded co-tuned row in float64 and prints
the float32 figures' relative error.
"""

from __future__ import annotations

import argparse
import copy
import time
import tomllib
from pathlib import Path

from co_tuning import COLUMNS, cell  # the co-tuning study's table, the same columns

from ara_jax.app._xla import with_fast_loops

HERE = Path(__file__).resolve().parent


def main(argv=None):
    import os

    os.environ["XLA_FLAGS"] = with_fast_loops(os.environ.get("XLA_FLAGS", ""), free_base=True)
    from ara_jax.app.tuning import evaluate
    from ara_jax.config.gains import load_gains
    from ara_jax.config.schema import apply_override, resolve
    from ara_jax.config.tune import parse_tune

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--float64", action="store_true", help="rerun the cascaded co-tuned row")
    args = ap.parse_args(argv)

    out: dict[str, dict] = {}
    for kind, name in (("geometric", "coupled_hover"), ("cascaded", "coupled_hover_cascaded")):
        raw = tomllib.loads((HERE / f"{name}.toml").read_text())
        plain = {k: v for k, v in raw.items() if k != "tune"}
        holdout = parse_tune(raw, resolve(raw)).holdout
        doc = load_gains(HERE / "tuned" / f"{name}.json")
        out[f"{kind}, paper arm gains, default flight gains, static"] = doc["metrics"]["before"][
            "holdout"
        ]
        t0 = time.perf_counter()
        none = resolve(apply_override(copy.deepcopy(plain), "flight.arm_compensation", "none"))
        out[f"{kind}, paper arm gains, default flight gains, none"] = evaluate(none, holdout)
        print(f"{kind}, none: {time.perf_counter() - t0:.0f} s", flush=True)
        out[f"{kind}, arm and flight co-tuned (regret), static"] = doc["metrics"]["after"][
            "holdout"
        ]
        if args.float64 and kind == "cascaded":
            from ara_jax.config.gains import apply_gains

            t0 = time.perf_counter()
            cfg = resolve(apply_override(apply_gains(plain, doc), "sim.precision", "float64"))
            out["float64"] = evaluate(cfg, holdout)
            print(f"cascaded co-tuned, float64: {time.perf_counter() - t0:.0f} s", flush=True)
    print(f"\nHeld-out grid: {holdout.size} scenarios, float32\n")
    print("| flight, gains, compensation | " + " | ".join(c[1] for c in COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for name, m in out.items():
        if name != "float64":
            print(f"| {name} | " + " | ".join(cell(m[k], f) for k, _, f in COLUMNS) + " |")
    if "float64" in out:
        a, b = out["cascaded, arm and flight co-tuned (regret), static"], out["float64"]
        keys = [k for k, _, _ in COLUMNS[:5]]
        rel = [abs(a[k] - b[k]) / abs(b[k]) for k in keys]
        print("\nfloat32 against float64, cascaded co-tuned: " + ", ".join(
            f"{k} {x:.2e}" for k, x in zip(keys, rel)
        ))  # fmt: skip


if __name__ == "__main__":
    main()
