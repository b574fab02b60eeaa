"""The payload study: robust against adaptive RBF over payload and Coulomb friction.

Runs ``experiments/payload_sweep.toml``, one sweep whose ``controller.kind`` is a structural axis
(a compiled program per kind, one results.csv with a ``controller.kind`` column), draws each
kind's figures, and the kinds side by side (``payload_sweep.png``) with a summary table.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config.load import load_raw
from ..config.schema import resolve
from ..config.sweep import parse_sweep
from ..io.files import atomic_write_text, mark_out_dir, save_figure
from .sweep import run_structured_sweep, sweep_plots

__all__ = ["payload_study"]


def payload_study(out: Path, config: Path, overrides=(), progress=print) -> dict:
    """Run the sweep of ``config`` (structural axes allowed) into ``out``; returns
    ``{combination name: (numeric spec, SweepResult of that combination)}``, the name being
    the structural values joined by ", " (``"adaptive_rbf"``, ``"robust"`` for the shipped
    file)."""
    out = mark_out_dir(out)
    raw = load_raw(config, overrides)
    spec = parse_sweep(raw, resolve(raw))
    combos = spec.combinations() if spec.structure else [()]
    cfg = resolve(raw)
    progress(
        f"payload sweep: {spec.numeric_size} scenarios for each of {len(combos)} "
        f"controller setting(s), {cfg['sim.t_final']:g} s each ..."
    )
    res = run_structured_sweep(raw, spec, out)
    sweep_plots(out, spec, res)
    parts = res.parts if spec.structure else [res]
    names = [", ".join(str(v) for v in c) or "sweep" for c in combos]
    results = {name: (spec.numeric(), part) for name, part in zip(names, parts)}
    save_figure(_compare(results, cfg["sim.settle_time"]), out / "payload_sweep.png")
    text = _summary(results)
    atomic_write_text(out / "summary.md", text)
    progress(text)
    return results


def _compare(results, settle_time: float):
    import matplotlib.pyplot as plt

    from .sweep_plots import grid_view

    names = list(results)
    fig, axes = plt.subplots(1, len(names) + 1, figsize=(5.4 * (len(names) + 1), 4.8))
    zs = {}
    for name in names:
        _spec, res = results[name]
        ok = np.asarray([s == "ok" for s in res.status])
        y = np.where(ok, res.metrics["rms_error_settled"].max(axis=1), np.nan)
        zs[name] = grid_view(res.values, y, ok, 0, 1)
    vmax = np.nanmax([np.nanmax(z[2]) for z in zs.values()])
    for ax, name in zip(axes[:-1], names):
        xs, ys, Z, bad = zs[name]
        hx = (xs[-1] - xs[0]) / max(len(xs) - 1, 1) / 2  # cells centred on the grid values
        hy = (ys[-1] - ys[0]) / max(len(ys) - 1, 1) / 2
        im = ax.imshow(
            Z,
            origin="lower",
            aspect="auto",
            vmin=0,
            vmax=vmax,
            cmap="viridis",
            extent=(xs[0] - hx, xs[-1] + hx, ys[0] - hy, ys[-1] + hy),
        )
        bb, aa = np.nonzero(bad)
        if len(aa):
            ax.plot(xs[aa], ys[bb], "x", color="red", ms=9, mew=2, label="diverged")
            ax.legend(loc="upper right")
        ax.set_title(f"{name}: settled RMS error (max over joints)")
        ax.set_xlabel("payload mass (kg)")
        ax.set_ylabel("Coulomb friction (N m)")
        fig.colorbar(im, ax=ax, label="rad")
    ax = axes[-1]
    for name in names:
        xs, ys, Z, _ = zs[name]
        for b in sorted({0, len(ys) // 2, len(ys) - 1}):
            ax.plot(xs, Z[b], marker="o", ms=3, label=f"{name}, Coulomb {ys[b]:g} N m")
    ax.set_xlabel("payload mass (kg)")
    ax.set_ylabel("settled RMS error (rad)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.suptitle(f"Case 7.2 plant: {' against '.join(names)} (settled: t >= {settle_time:g} s)")
    fig.tight_layout()
    return fig


def _summary(results) -> str:
    lines = [
        "| controller | scenarios | ok | diverged | median settled RMS (rad) | worst (rad) | "
        "wall (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, (_spec, res) in results.items():
        ok = np.asarray([s == "ok" for s in res.status])
        e = res.metrics["rms_error_settled"].max(axis=1)[ok]
        lines.append(
            f"| {name} | {len(ok)} | {ok.sum()} | {(~ok).sum()} | "
            f"{np.median(e):.4f} | {np.max(e):.4f} | {res.wall_s:.1f} |"
        )
    return "\n".join(lines) + "\n"
