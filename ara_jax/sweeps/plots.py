"""Sweep figures: a metric against one axis (one line per value of another) and heatmaps.

Diverged and non-finite scenarios are marked, never averaged in: a line or cell that contains one
shows it as a red cross and leaves its value out.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_metric_lines", "plot_heatmap", "grid_view"]


def grid_view(values: np.ndarray, y: np.ndarray, ok: np.ndarray, ax_i: int, ax_j: int | None):
    """Group scenarios by one or two axes (grid sweeps); other axes are reduced by the median of
    the scenarios that are ok. Returns (xs, ys_or_None, Z (ny, nx), bad (ny, nx))."""
    xs = np.unique(values[:, ax_i])
    ys = np.unique(values[:, ax_j]) if ax_j is not None else np.array([0.0])
    Z = np.full((len(ys), len(xs)), np.nan)
    bad = np.zeros((len(ys), len(xs)), bool)
    for a, x in enumerate(xs):
        for b, yv in enumerate(ys):
            sel = values[:, ax_i] == x
            if ax_j is not None:
                sel &= values[:, ax_j] == yv
            if not sel.any():
                continue
            bad[b, a] = bool((~ok[sel]).any())
            good = sel & ok
            if good.any():
                Z[b, a] = np.median(y[good])
    return xs, (ys if ax_j is not None else None), Z, bad


def plot_metric_lines(values, y, ok, names, ax_i, ax_j=None, metric="metric", title=""):
    xs, ys, Z, bad = grid_view(values, y, ok, ax_i, ax_j)
    fig, ax = plt.subplots(figsize=(8, 5))
    for b in range(Z.shape[0]):
        label = f"{names[ax_j]} = {ys[b]:g}" if ys is not None else None
        line = ax.plot(xs, Z[b], marker="o", ms=3, label=label)[0]
        if bad[b].any():
            top = np.nanmax(Z) if np.isfinite(Z).any() else 1.0
            ax.plot(
                xs[bad[b]], np.full(bad[b].sum(), top), "x", color="red", ms=8, mec=line.get_color()
            )
    if np.isfinite(Z).all() and np.all(Z > 0) and Z.max() / max(Z.min(), 1e-300) > 50:
        ax.set_yscale("log")
    ax.set_xlabel(names[ax_i])
    ax.set_ylabel(metric)
    ax.set_title(title or f"{metric} (x: diverged in this group, left out)")
    ax.grid(alpha=0.3)
    if ys is not None:
        ax.legend(fontsize=8)
    return fig


def plot_heatmap(values, y, ok, names, ax_i, ax_j, metric="metric", title=""):
    xs, ys, Z, bad = grid_view(values, y, ok, ax_i, ax_j)
    fig, ax = plt.subplots(figsize=(7, 5.5))
    im = ax.imshow(
        Z,
        origin="lower",
        aspect="auto",
        cmap="viridis",
        extent=(-0.5, len(xs) - 0.5, -0.5, len(ys) - 0.5),
    )
    fig.colorbar(im, ax=ax, label=metric)
    bb, aa = np.nonzero(bad)
    ax.plot(aa, bb, "x", color="red", ms=10, mew=2, label="diverged")
    ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs], rotation=45)
    ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
    ax.set_xlabel(names[ax_i])
    ax.set_ylabel(names[ax_j])
    ax.set_title(title or metric)
    if bad.any():
        ax.legend(loc="upper right", fontsize=8)
    return fig
