"""The payload study: robust against adaptive RBF over payload and Coulomb friction.

Runs ``experiments/payload_sweep.toml`` as given (adaptive RBF) and again with the robust
controller on Table 2's arm as its calculated model, then draws both side by side.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .._errors import AraNotice
from ..config.schema import resolve
from ..io.files import atomic_write_text, mark_out_dir, save_figure
from ..runner import load_raw
from ..sweeps.cli import sweep_plots
from ..sweeps.run import run_sweep
from ..sweeps.spec import parse_sweep
from .reproduce import ROBUST_ON_7_2

__all__ = ["payload_study"]


def payload_study(out: Path, config: Path, overrides=(), progress=print) -> dict:
    out = mark_out_dir(out)
    results = {}
    for name, extra in (("adaptive_rbf", []), ("robust", ROBUST_ON_7_2)):
        with warnings.catch_warnings():
            # The robust sweep reuses the adaptive one's file: its RBF table is unused on purpose.
            warnings.simplefilter("ignore", AraNotice)
            raw = load_raw(config, [*overrides, *extra])
        cfg = resolve(raw)
        spec = parse_sweep(raw, cfg)
        progress(f"payload sweep, {name}: {spec.size} scenarios of {cfg['sim.t_final']:g} s ...")
        res = run_sweep(cfg, spec, out / name)
        sweep_plots(out / name, spec, res)
        results[name] = (spec, res)
    fig = _compare(results)
    save_figure(fig, out / "payload_sweep.png")
    text = _summary(results)
    atomic_write_text(out / "summary.md", text)
    print(text)
    return results


def _compare(results):
    import matplotlib.pyplot as plt

    from ..sweeps.plots import grid_view

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    names = list(results)
    zs = {}
    for name in names:
        spec, res = results[name]
        ok = np.asarray([s == "ok" for s in res.status])
        y = np.where(ok, res.metrics["rms_error_settled"].max(axis=1), np.nan)
        zs[name] = grid_view(res.values, y, ok, 0, 1)
    vmax = np.nanmax([np.nanmax(z[2]) for z in zs.values()])
    for ax, name in zip(axes[:2], names):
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
    ax = axes[2]
    for name in names:
        xs, ys, Z, _ = zs[name]
        for b in (0, len(ys) // 2, len(ys) - 1):
            ax.plot(xs, Z[b], marker="o", ms=3, label=f"{name}, Coulomb {ys[b]:g}")
    ax.set_xlabel("payload mass (kg)")
    ax.set_ylabel("settled RMS error (rad)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle("Case 7.2 plant: adaptive RBF against robust (t >= 2 s)")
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
