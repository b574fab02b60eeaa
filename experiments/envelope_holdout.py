"""Tuned gains against the paper's over a study's held-out grid, scenario by scenario
(docs/tuning.md, "Where tuned gains hold").

    python experiments/envelope_holdout.py experiments/tune_actuated.toml \\
        --gains out/tune_actuated/tuned.json --gains experiments/tuned/tune_actuated_cvar.json \\
        --inside plant.payload_mass=0:2 --inside disturbance.coulomb=15:35 \\
        --figure docs/img/envelope_tune_actuated --json out/envelope_holdout.json

Runs ``[tune.holdout]`` (the evaluation's own sign and horizon) with the config's gains (the
baseline: the paper's) and with each ``--gains``, at ``--precision`` (float64 by default),
through the sweep machinery ``ara-jax tune`` evaluates with; marks each scenario feasible or
not (:func:`ara_jax.batch.envelope.feasible_grid`), and prints per joint, over the feasible
scenarios that no run diverged on, the share where the tuned gains are worse than the baseline,
the median and worst ratio, and the medians inside the ``--inside`` box (the old training
range). ``--figure PREFIX`` draws the ratio's map over the first two axes (the median over the
others, seeds) for each ``--gains`` as PREFIX_<n>.png; ``--json`` writes the figures.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from ara_jax._x64 import ensure_x64  # noqa: E402
from ara_jax.app.envelope import plot_envelope  # noqa: E402
from ara_jax.app.sweep import sweep_config  # noqa: E402
from ara_jax.batch.envelope import compare, feasible_grid  # noqa: E402
from ara_jax.config.gains import apply_gains, load_gains  # noqa: E402
from ara_jax.config.schema import key_unit, load_toml, resolve, sim_settings  # noqa: E402
from ara_jax.config.sweep import sweep_axes, sweep_base  # noqa: E402
from ara_jax.config.tune import baseline_raw, parse_tune  # noqa: E402
from ara_jax.io.files import save_figure  # noqa: E402


def _run(raw: dict, spec, precision: str):
    r = copy.deepcopy(raw)
    r.setdefault("sim", {})["precision"] = precision
    cfg = resolve(r)
    t0 = time.perf_counter()
    res = sweep_config(cfg, spec, None, progress=False)
    ok = np.asarray([s == "ok" for s in res.status])
    e = res.metrics["rms_error_settled"]
    if "ee_error_rms_settled" in res.metrics:  # a free base: the end effector's as a third column
        e = np.concatenate([e, res.metrics["ee_error_rms_settled"][:, None]], axis=1)
    return cfg, e, ok, time.perf_counter() - t0


def _median_map(spec, values, ratio, feas):
    """The ratio's median over every axis past the first two (the seeds), on their grid."""
    keys = [a.key for a in spec.axes[:2]]
    xs = [np.unique(values[:, k]) for k in range(2)]
    rows, ok, margin = [], [], []
    for x in xs[0]:
        for y in xs[1]:
            sel = np.isclose(values[:, 0], x) & np.isclose(values[:, 1], y)
            rows.append(np.nanmedian(ratio[sel], axis=0))
            ok.append(bool(feas.feasible[sel].all()))
            margin.append(float(np.min(feas.margin[sel])))
    grid_axes = [
        {"key": k, "start": float(x[0]), "stop": float(x[-1]), "num": len(x), "unit": key_unit(k)}
        for k, x in zip(keys, xs)
    ]
    mesh = np.stack([m.reshape(-1) for m in np.meshgrid(*xs, indexing="ij")], axis=1)
    return {
        "axes": grid_axes,
        "grid": {
            "values": mesh,
            "feasible": np.asarray(ok),
            "margin": margin,
            "tuned": np.asarray(rows),
            "baseline": np.ones_like(np.asarray(rows)),
        },
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config")
    ap.add_argument("--gains", action="append", required=True, help="a tuned.json (repeatable)")
    ap.add_argument("--precision", default="float64")
    ap.add_argument("--inside", action="append", default=[], metavar="KEY=LO:HI")
    ap.add_argument("--tolerance", type=float, default=0.10, help="the 'never worse by' margin")
    ap.add_argument("--figure", metavar="PREFIX")
    ap.add_argument("--json", metavar="PATH")
    args = ap.parse_args(argv)
    if args.precision == "float64":
        ensure_x64()
    raw = load_toml(args.config)
    base_raw = {k: v for k, v in raw.items() if k not in ("tune", "sweep")}
    spec_t = parse_tune(raw, resolve(base_raw))
    spec = spec_t.holdout
    paper = baseline_raw(raw, spec_t)
    cfg_p, e_p, ok_p, wall = _run(paper, spec, args.precision)
    values = spec.values()
    axes = sweep_axes(cfg_p, spec, "tune.holdout")
    feas = feasible_grid(sweep_base(cfg_p, spec), axes, values, sim_settings(cfg_p))
    print(
        f"{args.config}: {len(values)} held-out scenarios at {args.precision}, "
        f"{int(feas.feasible.sum())} feasible; baseline (the config's gains) in {wall:.0f} s"
    )
    inside = np.ones(len(values), bool)
    for text in args.inside:
        key, _, rng = text.partition("=")
        lo, hi = (float(x) for x in rng.split(":"))
        k = [a.key for a in spec.axes].index(key)
        inside &= (values[:, k] >= lo - 1e-12) & (values[:, k] <= hi + 1e-12)
    report = {
        "config": args.config,
        "precision": args.precision,
        "scenarios": int(len(values)),
        "feasible": int(feas.feasible.sum()),
        "inside": int(inside.sum()),
        "baseline_inside_median": np.median(e_p[inside & ok_p], axis=0).tolist(),
        "gains": {},
    }
    for n, path in enumerate(args.gains):
        cfg_t, e_t, ok_t, wall = _run(apply_gains(paper, load_gains(path)), spec, args.precision)
        mask = feas.feasible & ok_p & ok_t
        stats = compare(e_t, e_p, mask)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = e_t / e_p
        beyond = np.any(r[mask][:, :2] > 1.0 + args.tolerance, axis=1)  # the joints
        worse_any = np.any(r[mask][:, :2] > 1.0, axis=1)
        med_in = np.median(e_t[inside & ok_t], axis=0).tolist()
        rec = {
            **stats,
            "compared": int(mask.sum()),
            "diverged": int((~ok_t).sum()),
            "worse_any_fraction": float(worse_any.mean()) if mask.any() else None,
            "beyond_tolerance": int(beyond.sum()),
            "inside_median": med_in,
            "wall_s": wall,
        }
        report["gains"][path] = rec
        print(f"\n{path} ({wall:.0f} s): {rec['compared']} feasible scenarios compared")
        for j in range(e_t.shape[1] if mask.any() else 0):
            what = f"joint {j + 1}" if j < 2 else "end effector"
            print(
                f"  {what}: worse than the baseline on "
                f"{100 * stats['worse_fraction'][j]:.1f}%, ratio median "
                f"{stats['median'][j]:.3f}, p95 {stats['p95'][j]:.3f}, worst "
                f"{stats['worst'][j]:.3f}; inside median {med_in[j]:.4g} "
                f"(baseline {report['baseline_inside_median'][j]:.4g})"
            )
        every = ok_p & ok_t  # the infeasible scenarios too: what a plain grid would count
        if (every & ~feas.feasible).any():
            past = compare(e_t, e_p, every & ~feas.feasible)
            sel = every & ~feas.feasible
            med_t, med_p = np.median(e_t[sel], axis=0), np.median(e_p[sel], axis=0)
            rec["infeasible"] = {**past, "scenarios": int(sel.sum()), "median": med_t.tolist()}
            rec["infeasible"]["baseline_median"] = med_p.tolist()
            print(
                f"  past the limits ({int(sel.sum())} scenarios, not counted above): worse on "
                f"{np.round(100 * np.asarray(past['worse_fraction'])[:2], 1)}%, ratio median "
                f"{np.round(past['median'][:2], 3)}, worst {np.round(past['worst'][:2], 3)}; "
                f"median error {np.round(med_t[:2], 4)} against {np.round(med_p[:2], 4)}"
            )
        if not mask.any():
            print(f"  no feasible scenario to compare; diverged {rec['diverged']}")
            continue
        print(
            f"  either joint worse on {100 * rec['worse_any_fraction']:.1f}%; worse by more than "
            f"{100 * args.tolerance:.0f}% on {rec['beyond_tolerance']}; diverged {rec['diverged']}"
        )
        if args.figure:
            block = _median_map(spec, values, r, feas)
            title = f"{Path(path).name} against the config's gains (held out, median over seeds)"
            fig = plot_envelope(block, title)
            out = save_figure(fig, f"{args.figure}_{n}.png")
            print(f"  wrote {out}")
    if args.json:
        from ara_jax.io.files import to_jsonable

        Path(args.json).write_text(json.dumps(to_jsonable(report), indent=1))


if __name__ == "__main__":
    main()
