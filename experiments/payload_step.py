"""The cascaded flight controller beside the geometric one when the payload changes in flight
(docs/free_flight.md §12, "A payload step"):

    python experiments/payload_step.py [--mass 2.0] [--time 5.0] [--t-final 10.0]

The co-tuning study's robot and air (experiments/coupled_hover.toml without its [tune]: the
heavy preset, the paper's adaptive RBF arm on case 7.2's reference, 1 kg at the tip, a 5 N wind
along x with a 3 N gust at 0.5 Hz), the payload stepped from 1 kg to ``--mass`` at ``--time``
(``[payload_step]``: the plant changes, the controllers are not told), one run of each flight
kind (geometric, cascaded) under each compensation (static, none) with the default gains, and
with the co-tuned gains of experiments/tuned/ (their own compensation, static); float64, dt as
the study's. Prints a markdown table: the end effector's RMS error before the step (from the
settle time) and after it, its worst after it, the body's largest distance from its set point
and its largest sag below it after the step, the largest tilt and the rotors' saturated share.
"""

from __future__ import annotations

import argparse
import copy
import time
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
STUDIES = {"geometric": "coupled_hover", "cascaded": "coupled_hover_cascaded"}


def _run(raw: dict):
    import jax
    import jax.numpy as jnp

    from ara_jax.config.build import build_free_scenario
    from ara_jax.config.schema import resolve, sim_settings
    from ara_jax.sim.free_flight import free_outcome
    from ara_jax.sim.free_metrics import ee_error, set_point

    cfg = resolve(raw)
    settings = sim_settings(cfg)
    sc = build_free_scenario(cfg, jnp.float64)
    m, tr = jax.jit(lambda s: free_outcome(s, settings))(sc)
    e = np.asarray(ee_error(tr, sc))
    t = np.asarray(tr.t)
    p_set = np.asarray(set_point(sc)[0])
    return cfg, m, t, e, np.asarray(tr.state.p) - p_set


def main(argv=None) -> int:
    from ara_jax.config.gains import apply_gains, load_gains

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mass", type=float, default=2.0, help="the payload after the step (kg)")
    ap.add_argument("--time", type=float, default=5.0, help="when the payload changes (s)")
    ap.add_argument("--t-final", type=float, default=10.0, help="the horizon (s)")
    args = ap.parse_args(argv)

    rows = []
    for kind, name in STUDIES.items():
        raw = tomllib.loads((HERE / f"{name}.toml").read_text())
        raw.pop("tune", None)
        raw["payload_step"] = {"time": args.time, "mass": args.mass}
        raw["sim"].update(t_final=args.t_final, precision="float64")
        runs = [(f"{kind}, default gains, {c}", c, None) for c in ("static", "none")]
        runs.append((f"{kind}, co-tuned gains, static", "static", HERE / "tuned" / f"{name}.json"))
        for label, comp, gains in runs:
            r = copy.deepcopy(raw)
            r.setdefault("flight", {})["arm_compensation"] = comp
            if gains is not None:
                r = apply_gains(r, load_gains(gains))
            t0 = time.perf_counter()
            cfg, m, t, e, dp = _run(r)
            settle = float(cfg["sim.settle_time"])
            pre = (t >= settle) & (t < args.time)
            post = t >= args.time
            rows.append((
                label,
                np.sqrt(np.mean(e[pre] ** 2)), np.sqrt(np.mean(e[post] ** 2)), e[post].max(),
                float(m["base_position_error_max"]), -dp[post, 2].min(), float(m["tilt_max"]),
                float(m["rotor_saturation_fraction"]), bool(m["diverged"]),
            ))  # fmt: skip
            print(f"{label}: {time.perf_counter() - t0:.0f} s", flush=True)
    print(
        f"\nThe payload 1 kg -> {args.mass:g} kg at t = {args.time:g} s, {args.t_final:g} s, "
        "float64\n"
    )
    print("| flight, gains, compensation | end effector RMS before the step (m) | RMS after "
          "(m) | worst after (m) | body max (m) | body sag after (m) | tilt max (rad) | rotor "
          "saturation | diverged |")  # fmt: skip
    print("|---" * 9 + "|")
    for label, *v in rows:
        cells = [f"{x:.4g}" for x in v[:-1]] + ["yes" if v[-1] else "no"]
        print(f"| {label} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
