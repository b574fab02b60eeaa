"""``ara-jax reproduce``: the paper's section 7 (docs/paper.md), Figs. 5-10 and a metrics table.

Three runs: 7.1 (robust controller, Table 2 arm, model 0.9 x true, 15 sgn(dq)); 7.2 (adaptive RBF
controller on the high-uncertainty lumped plant, 25 sgn(dq)); and the robust controller on 7.2's
plant with Table 2's arm as its calculated model, beside the adaptive one.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from .._errors import AraNotice
from ..config.load import load_config
from ..io.files import atomic_write_text, mark_out_dir, save_figure, write_json
from . import figures as figs
from .outputs import write_run
from .run import run

__all__ = ["reproduce", "CLAIM", "claim_check"]

CLAIM = "after about 2 s the actual trajectories roughly overlap the references (Figs. 7-8)"
#: "Roughly overlap", made measurable: settled RMS error below this fraction of the amplitude.
OVERLAP_FRACTION = 0.10

ROBUST_ON_7_2 = [
    "controller.kind='robust'",
    "controller.model.model='lumped'",
    "controller.model.preset='table2'",
    "controller.model_scale=1.0",
]


def claim_check(metrics: dict, amplitude) -> tuple[bool, list[float]]:
    """Settled RMS error as a fraction of the reference amplitude, and whether it is < 10%."""
    if metrics["diverged"]:
        return False, [float("nan"), float("nan")]
    frac = [metrics["rms_error_settled"][j] / abs(float(amplitude[j])) for j in range(2)]
    return all(f < OVERLAP_FRACTION for f in frac), frac


def _row(case, cfg, m):
    def f(key, j):
        v = m[key][j] if not m["diverged"] else None
        return "diverged" if v is None else f"{v:.4g}"

    return (
        f"| {case} | {cfg['controller.kind']} | "
        + " | ".join(
            f"{f(k, 0)} / {f(k, 1)}"
            for k in (
                "rms_error_settled",
                "max_abs_error_settled",
                "rms_torque",
                "torque_variation",
            )
        )
        + " |"
    )


def reproduce(out: Path, configs: Path, progress=print) -> dict:
    """Run the three cases, write their folders, Figs. 5-10 and summary.md; return the metrics."""
    out = mark_out_dir(out)
    cases = {
        "7.1": (configs / "paper_7_1.toml", []),
        "7.2": (configs / "paper_7_2.toml", []),
        "7.2-robust": (configs / "paper_7_2.toml", ROBUST_ON_7_2),
    }
    results, cfgs = {}, {}
    for i, (case, (path, overrides)) in enumerate(cases.items(), 1):
        with warnings.catch_warnings():
            # The robust case reuses 7.2's file: its [controller.rbf] table is unused on purpose.
            warnings.simplefilter("ignore", AraNotice)
            cfg = load_config(path, overrides)
        progress(
            f"[{i}/{len(cases)}] case {case}: {cfg['controller.kind']} controller, "
            f"{cfg['plant.model']} plant, {cfg['sim.t_final']:g} s ..."
        )
        res = run(cfg)
        write_run(out / f"case_{case.replace('.', '_')}", cfg, res, title=f"case {case}")
        results[case], cfgs[case] = res, cfg
        progress(f"      done in {res.wall_s:.1f} s")

    t71, t72, t72r = (results[c].trajectory for c in ("7.1", "7.2", "7.2-robust"))
    st = float(cfgs["7.2"]["sim.settle_time"])
    fig_paths = {
        "fig5_6_states_7_1.png": figs.plot_states(
            t71, "Figs. 5-6: states of joints 1 and 2, case 7.1", st
        ),
        "fig7_positions_7_2.png": figs.plot_positions(
            t72, "Fig. 7: position of joints 1 and 2, case 7.2"
        ),
        "fig8_speeds_7_2.png": figs.plot_speeds(t72, "Fig. 8: speed of joints 1 and 2, case 7.2"),
        "fig9_torques_7_2.png": figs.plot_torques(t72, "Fig. 9: control inputs, case 7.2"),
        "fig10_estimates_7_2.png": figs.plot_estimates(t72, "Fig. 10: estimated M, C, G, case 7.2"),
        "compare_7_2_errors.png": figs.plot_errors(
            {"adaptive RBF": t72, "robust (Table 2 model)": t72r},
            "Case 7.2: tracking error, adaptive RBF against robust",
            st,
        ),
    }
    for name, fig in fig_paths.items():
        save_figure(fig, out / name)

    lines = [
        "| case | controller | rms_error_settled (rad) j1 / j2 | max_abs_error_settled (rad) | "
        "rms_torque (N m) | torque_variation (N m/s) |",
        "|---|---|---|---|---|---|",
    ]
    for case in cases:
        lines.append(_row(case, cfgs[case], results[case].metrics))
    ok, frac = claim_check(results["7.2"].metrics, cfgs["7.2"]["reference.amplitude"])
    okr, fracr = claim_check(results["7.2-robust"].metrics, cfgs["7.2"]["reference.amplitude"])
    verdict = [
        "",
        f"Paper's claim (7.2): {CLAIM}.",
        f"Measured (t >= {st:g} s): adaptive RBF settled RMS error = "
        f"{100 * frac[0]:.1f}% / {100 * frac[1]:.1f}% of the reference amplitude "
        f"(joints 1 / 2): the claim {'HOLDS' if ok else 'does NOT hold'} "
        f"(criterion: below {100 * OVERLAP_FRACTION:.0f}% on both joints).",
        f"Robust controller on the same plant: {100 * fracr[0]:.1f}% / {100 * fracr[1]:.1f}% "
        f"({'within' if okr else 'outside'} the criterion).",
    ]
    text = "\n".join(lines + verdict) + "\n"
    atomic_write_text(out / "summary.md", text)
    summary = {
        case: {"metrics": results[case].metrics, "wall_s": results[case].wall_s} for case in cases
    }
    summary["claim"] = {
        "text": CLAIM,
        "criterion": f"rms_error_settled < {OVERLAP_FRACTION} x amplitude on both joints",
        "adaptive_fraction": frac,
        "adaptive_holds": ok,
        "robust_fraction": fracr,
        "robust_holds": okr,
    }
    write_json(out / "summary.json", summary)
    print(text)
    return {c: results[c].metrics for c in cases}
