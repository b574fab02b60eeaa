"""The trade-off a controls engineer chooses from: settled error against torque variation, one
tuning run per value of ``tune.weight_variation`` on the actuated study (docs/tuning.md#actuated).

Each run tunes experiments/tune_actuated.toml (shortened: one node count, fewer generations, a
smaller held-out grid; every setting below is printed) and evaluates the held-out grid; the plot
shows the held-out median settled error against the median torque variation, one point per
weight, with the paper's settings for reference.

    python experiments/tradeoff.py --out out/tradeoff
    python experiments/tradeoff.py --out out/tradeoff --float64-check   # re-evaluate its tuned
        # gains (and the paper's settings) on the same held-out grid at float64
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)  # a program of its own: float64 as the command runs

HERE = Path(__file__).resolve().parent
WEIGHTS = (1e-9, 1e-7, 1e-6, 1e-5)
SHORT = ["tune.steps=12", "tune.patience=0", "tune.structure.nodes=[7]"]


def shorten(raw: dict) -> dict:
    """A 100-scenario held-out grid (5 payloads x 5 Coulomb values x 4 seeds)."""
    axes = raw["tune"]["holdout"]["axes"]
    axes["plant.payload_mass"]["num"] = 5
    axes["disturbance.coulomb"]["num"] = 5
    axes["sensor.seed"]["values"] = [101, 102, 103, 104]
    return raw


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/tradeoff")
    ap.add_argument("--config", default=str(HERE / "tune_actuated.toml"))
    ap.add_argument("--weights", type=float, nargs="*", default=list(WEIGHTS))
    ap.add_argument("--float64-check", action="store_true", help="re-evaluate --out at float64")
    a = ap.parse_args()
    if a.float64_check:
        return float64_check(a)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ara_jax.app.tune import tune
    from ara_jax.config.load import load_raw
    from ara_jax.config.schema import resolve
    from ara_jax.config.tune import parse_tune
    from ara_jax.io.files import prepare_out_dir

    out = prepare_out_dir(a.out, force=True)
    rows, before = [], None
    for w in a.weights:
        sets = [*SHORT, f"tune.weight_variation={w:g}"]
        print(f"== weight_variation = {w:g}: {' '.join(sets)}, {shorten.__doc__}", flush=True)
        raw = shorten(load_raw(a.config, sets))
        spec = parse_tune(raw, resolve(raw))
        res = tune(raw, spec, out / f"w_{w:g}", progress=lambda s: print("  " + s, flush=True))
        m = res.gains["metrics"]
        before = m["before"]["holdout"]
        after = m["after"]["holdout"]
        rows.append(
            {
                "weight_variation": w,
                "rms_error_settled_median_1": after["rms_error_settled_median"][0],
                "rms_error_settled_median_2": after["rms_error_settled_median"][1],
                "torque_variation_median_1": after["torque_variation_median"][0],
                "torque_variation_median_2": after["torque_variation_median"][1],
                "diverged": after["diverged"],
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    with open(out / "tradeoff.csv", "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for j, ax in enumerate(axes):
        x = [r[f"torque_variation_median_{j + 1}"] for r in rows]
        y = [r[f"rms_error_settled_median_{j + 1}"] for r in rows]
        ax.plot(x, y, "o-", label="tuned")
        for r, xi, yi in zip(rows, x, y):
            ax.annotate(
                f"{r['weight_variation']:g}",
                (xi, yi),
                textcoords="offset points",
                xytext=(4, 4),
                fontsize=8,
            )
        ax.plot(
            [before["torque_variation_median"][j]],
            [before["rms_error_settled_median"][j]],
            "s",
            color="0.4",
            label="paper settings",
        )
        ax.set_xlabel(f"median torque variation, joint {j + 1} (N m/s)")
        ax.set_ylabel(f"median settled RMS error, joint {j + 1} (rad)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("Held-out trade-off: one tuning run per weight_variation (labels)")
    fig.savefig(out / "tradeoff.png", dpi=120, bbox_inches="tight")
    print(f"wrote {out}/tradeoff.csv and tradeoff.png")


def float64_check(a):
    """The held-out medians of each tuned.json under --out (and the paper's settings), at the
    default precision and at float64, side by side."""
    import copy

    from ara_jax.app.tuning import evaluate
    from ara_jax.config.gains import apply_gains, load_gains
    from ara_jax.config.load import load_raw
    from ara_jax.config.schema import resolve
    from ara_jax.config.tune import parse_tune

    raw = shorten(load_raw(a.config, SHORT))
    holdout = parse_tune(raw, resolve(raw)).holdout
    base = {k: v for k, v in raw.items() if k != "tune"}
    cases = [("paper settings", base)]
    for w in a.weights:
        doc = load_gains(Path(a.out) / f"w_{w:g}" / "tuned.json")
        cases.append((f"{w:g}", apply_gains(copy.deepcopy(base), doc)))
    print(
        "| weight_variation | precision | settled RMS error, median (rad) "
        "| torque variation (N m/s) |"
    )
    print("|---|---|---|---|")
    for name, r in cases:
        for precision in ("compensated", "float64"):
            r = copy.deepcopy(r)
            r.setdefault("sim", {})["precision"] = precision
            m = evaluate(r, holdout)
            e, tv = m["rms_error_settled_median"], m["torque_variation_median"]
            print(
                f"| {name} | {precision} | {e[0]:.4g} / {e[1]:.4g} | {tv[0]:.0f} / {tv[1]:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
