"""Does tuning with the coupling in the loop matter (docs/free_flight.md §12)?

    python experiments/co_tuning.py [--no-float64]

The held-out grid of the study's first version (:data:`HOLDOUT`, 1,000 scenarios: payloads 0-2
kg x steady winds 0-10 N along earth x, each with a 3 N gust at 0.5 Hz; experiments/
coupled_hover.toml now spans its wider envelope) on the free-flying ``heavy`` robot,
flown by the adaptive RBF arm controller and the geometric flight controller with

- the paper's arm gains and the default flight gains, under each arm compensation;
- the arm's gains tuned on a prescribed base (experiments/tuned/coupled_hover_prescribed.json,
  ``ara-jax tune experiments/coupled_hover_prescribed.toml``), the default flight gains;
- the arm's and the flight gains tuned together on the free base by the CVaR of the end
  effector's error (experiments/tuned/coupled_hover_cvar.json, the first version of
  ``ara-jax tune experiments/coupled_hover.toml``; docs/tuning.md#envelope has the shipped one).

Each is evaluated at the study's float32 (the paper's static and the co-tuned figures are the
tuner's own evaluation, in tuned.json) and, for those two, rerun in float64. Prints markdown
tables: the end effector's settled RMS error (median, 95th percentile, worst), the body's
largest excursion and tilt, the rotors' saturation, the arm's joint error, divergences; and
each float32 figure's relative error against float64.
"""

from __future__ import annotations

import argparse
import copy
import time
import tomllib
from pathlib import Path

from ara_jax.app._xla import with_fast_loops

HERE = Path(__file__).resolve().parent
COLUMNS = (
    ("ee_error_rms_settled_median", "end effector RMS median (m)", "{:.4g}"),
    ("ee_error_rms_settled_p95", "p95 (m)", "{:.4g}"),
    ("ee_error_rms_settled_worst", "worst (m)", "{:.4g}"),
    ("base_position_error_max_worst", "body max (m)", "{:.3g}"),
    ("tilt_max_worst", "tilt max (rad)", "{:.3g}"),
    ("rotor_saturation_fraction_mean", "rotor saturation", "{:.3g}"),
    ("rms_error_settled_median", "joint RMS median (rad)", "{}"),
    ("diverged", "diverged", "{}"),
)


#: The study's held-out grid as the first version of coupled_hover.toml had it.
HOLDOUT = {
    "mode": "grid",
    "axes": {
        "plant.payload_mass": {"start": 0.0, "stop": 2.0, "num": 25},
        "wind.force[0]": {"start": 0.0, "stop": 10.0, "num": 40},
    },
}


def cell(v, fmt):
    if v is None:
        return "n/a"
    if isinstance(v, list):
        return " / ".join(f"{x:.3g}" for x in v)
    return fmt.format(v)


def main(argv=None):
    import os

    os.environ["XLA_FLAGS"] = with_fast_loops(os.environ.get("XLA_FLAGS", ""))
    from ara_jax.app.tuning import evaluate
    from ara_jax.config.gains import apply_gains, load_gains
    from ara_jax.config.schema import apply_override, resolve
    from ara_jax.config.sweep import parse_sweep

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--no-float64", action="store_true", help="skip the float64 reruns")
    args = ap.parse_args(argv)

    raw = tomllib.loads((HERE / "coupled_hover.toml").read_text())
    plain = {k: v for k, v in raw.items() if k != "tune"}
    holdout = parse_sweep({"sweep": HOLDOUT}, resolve(plain), table="holdout")
    co = load_gains(HERE / "tuned" / "coupled_hover_cvar.json")
    pres = load_gains(HERE / "tuned" / "coupled_hover_prescribed.json")
    runs = {}
    for comp in ("none", "static", "full"):
        runs[f"paper gains, {comp} compensation"] = apply_override(
            plain, "flight.arm_compensation", comp
        )
    runs["arm tuned on the prescribed base"] = apply_gains(plain, pres)
    runs["arm and flight tuned on the free base"] = apply_gains(plain, co)
    rerun = ("paper gains, static compensation", "arm and flight tuned on the free base")
    # The tuner evaluated the held-out grid before (the paper's gains, static) and after
    # (co-tuned) at the study's float32: those figures are its tuned.json's.
    out: dict[str, dict] = {
        f"{rerun[0]}|float32": co["metrics"]["before"]["holdout"],
        f"{rerun[1]}|float32": co["metrics"]["after"]["holdout"],
    }
    for name, r in runs.items():
        precisions = ("float32", "float64") if name in rerun and not args.no_float64 else ()
        for prec in ("float32", *precisions[1:]):
            if f"{name}|{prec}" in out:
                continue
            t0 = time.perf_counter()
            cfg = resolve(apply_override(copy.deepcopy(r), "sim.precision", prec))
            out[f"{name}|{prec}"] = evaluate(cfg, holdout)
            print(f"{name}, {prec}: {time.perf_counter() - t0:.0f} s", flush=True)
    print(f"\nHeld-out grid: {holdout.size} scenarios, float32\n")
    print("| gains | " + " | ".join(c[1] for c in COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for name in runs:
        m = out[f"{name}|float32"]
        print(f"| {name} | " + " | ".join(cell(m[k], f) for k, _, f in COLUMNS) + " |")
    if not args.no_float64:
        print("\nfloat32 against the float64 rerun (relative difference)\n")
        keys = [k for k, _, _ in COLUMNS[:5]]
        print("| gains | " + " | ".join(keys) + " |")
        print("|---" * (len(keys) + 1) + "|")
        for name in rerun:
            a, b = out[f"{name}|float32"], out[f"{name}|float64"]
            rel = [abs(a[k] - b[k]) / abs(b[k]) for k in keys]
            print(f"| {name} | " + " | ".join(f"{x:.2e}" for x in rel) + " |")
    pb = pres["metrics"]["before"]["validate"]["rms_error_settled_mean"]
    pa = pres["metrics"]["after"]["validate"]["rms_error_settled_mean"]
    print(f"\nthe prescribed-base tuning on its own validation set: joint RMS {pb:.4g} -> {pa:.4g}")


if __name__ == "__main__":
    main()
