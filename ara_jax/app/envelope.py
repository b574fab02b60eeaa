"""Envelopes in the command: ``ara-jax envelope CONFIG`` (where the reference can be followed),
the table and the map of a tuned.json's ``envelope`` block, and the one-line warning when gains
are used outside it."""

from __future__ import annotations

import warnings

import numpy as np

from .._errors import AraNotice, ConfigError
from ..batch.envelope import feasible_grid
from ..config.envelope import envelope_check
from ..config.schema import key_unit, sim_settings
from ..config.sweep import SweepSpec, sweep_axes, sweep_base
from ..io.files import prepare_out_dir, save_figure, write_csv

__all__ = [
    "envelope_table",
    "plot_envelope",
    "plot_feasibility",
    "warn_outside",
    "run_envelope_command",
]


def envelope_table(block: dict) -> list[str]:
    """tuned.json's ``envelope`` block as text lines: the region, the counts, and per joint (and
    the end effector) the median, 95th percentile and worst ratio of tuned to baseline error
    and where tuned is worse."""
    region = " x ".join(
        f"{a['key']} {a['start']:g}-{a['stop']:g}{' ' + a['unit'] if a.get('unit') else ''}"
        for a in block["axes"]
    )
    base = "the config's gains" if block["baseline"] == "config" else block["baseline"]
    lines = [
        f"envelope {region}: {block['scenarios']} grid scenarios, {block['feasible']} feasible, "
        f"{block['compared']} compared; tuned / baseline ({base}) {block['metric']}:",
        "               median    p95       worst     worse on",
    ]

    def row(name, d):
        def f(v, pct=False):
            return "n/a" if v is None else (f"{100 * v:.1f}%" if pct else f"{v:.3f}")

        cols = [f(d[k]) for k in ("median", "p95", "worst")] + [f(d["worse_fraction"], True)]
        return (f"  {name:12s} " + "  ".join(f"{c:8s}" for c in cols)).rstrip()

    for j, d in enumerate(block["joints"]):
        lines.append(row(f"joint {j + 1}", d))
    if "end_effector" in block:
        lines.append(row("end effector", block["end_effector"]))
    wf = block["worse_fraction"]
    lines.append(
        "  any joint worse on "
        + ("n/a" if wf is None else f"{100 * wf:.1f}%")
        + " of the scenarios compared"
    )
    return lines


def _part(j: int) -> str:
    """The name of column ``j`` of a ratio: the joints, then (a free base) the end effector."""
    return f"joint {j + 1}" if j < 2 else "end effector"


def _on_grid(shape: tuple[int, ...], values, *fields):
    """``[X, Y, field, ...]`` on a grid's first two axes (``shape``: points an axis, ``values``
    (N, n_axes) its scenarios in C order): the two axes' values, and each field, a pair of an
    (N, ...) array and how to reduce the axes past the first two (``np.max``...)."""
    n = len(shape)
    vals = np.asarray(values, float).reshape(*shape, n)
    first = (...,) + (0,) * (n - 2)
    extra = tuple(range(2, n))
    out = [vals[..., 0][first], vals[..., 1][first]]
    for arr, reduce in fields:
        a = np.asarray(arr).reshape(*shape, *np.shape(arr)[1:])
        out.append(reduce(a, axis=extra) if extra else a)
    return out


def plot_envelope(block: dict, title: str = "Tuned against baseline over the envelope"):
    """The map of the block's grid over its first two axes (a line over one): per joint the
    ratio of tuned to baseline settled error (log colour scale, 1 white), the contour where it
    is 1, and the feasibility boundary; infeasible scenarios hatched. Returns the figure."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    axes, g = block["axes"], block["grid"]
    tuned = np.asarray(g["tuned"], float)
    base = np.asarray(g["baseline"], float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = tuned / base
    feasible = np.asarray(g["feasible"], bool)
    margin = np.asarray([np.inf if m is None else m for m in g["margin"]], float)
    J = ratio.shape[1]
    label = [f"{a['key']}" + (f" ({a['unit']})" if a.get("unit") else "") for a in axes]
    fig, axs = plt.subplots(1, J, figsize=(5.2 * J, 4.3), squeeze=False)
    axs = axs[0]
    if len(axes) == 1:
        x = np.asarray(g["values"], float)[:, 0]
        for j, ax in enumerate(axs):
            ax.semilogy(x, ratio[:, j], "o-", label="tuned / baseline")
            ax.axhline(1.0, color="k", lw=0.8)
            if (~feasible).any():
                ax.axvspan(x[~feasible].min(), x[~feasible].max(), color="0.85", label="infeasible")
            ax.set_xlabel(label[0])
            ax.set_title(_part(j))
            ax.grid(alpha=0.3)
            ax.legend()
        axs[0].set_ylabel("settled RMS error, tuned / baseline")
        fig.suptitle(title)
        return fig
    # The first two axes; further axes (if any) reduced to their worst ratio.
    shape = tuple(int(a["num"]) for a in axes)
    X, Y, R, F, M = _on_grid(
        shape, g["values"], (ratio, np.max), (feasible, np.all), (margin, np.min)
    )
    finite = R[np.isfinite(R) & (R > 0)]
    span = max(np.max(np.abs(np.log10(finite))) if finite.size else 1.0, 0.05)
    norm = LogNorm(10**-span, 10**span)
    for j, ax in enumerate(axs):
        Z = np.where(np.isfinite(R[..., j]) & (R[..., j] > 0), R[..., j], np.nan)
        im = ax.pcolormesh(X, Y, Z, cmap="RdBu_r", norm=norm, shading="nearest")
        if np.nanmin(Z) < 1 < np.nanmax(Z):
            cs = ax.contour(X, Y, Z, levels=[1.0], colors="k", linewidths=1.0)
            ax.clabel(cs, fmt={1.0: "1"}, fontsize=8)
        if (~F).any():  # each infeasible cell hatched, on the cells the colours fill
            cells = np.ma.masked_where(F, np.ones_like(X))
            ax.pcolor(X, Y, cells, shading="nearest", hatch="///", facecolor="none",
                      edgecolor="0.3", linewidth=0.0, alpha=None, cmap=None)  # fmt: skip
        if np.isfinite(M).all() and M.min() < 0 < M.max():
            ax.contour(X, Y, M, levels=[0.0], colors="0.2", linewidths=2.0, linestyles="--")
        ax.set_xlabel(label[0])
        ax.set_ylabel(label[1])
        ax.set_title(f"{_part(j)}: tuned / baseline settled RMS error")
        ticks = np.unique(np.round(10 ** np.linspace(-span, span, 5), 3))
        bar = fig.colorbar(im, ax=ax, ticks=ticks)
        bar.ax.set_yticklabels([f"{t:.3g}" for t in ticks])
        bar.ax.minorticks_off()
    fig.suptitle(
        f"{title}\n(dashed: the feasibility boundary; hatched: past the hardware's limits)"
    )
    fig.tight_layout()
    return fig


def plot_feasibility(feas, axes, title: str):
    """The feasibility map over the first two axes (a line over one): the smallest relative
    margin ``1 - demand / limit``, its zero contour the boundary. Returns the figure."""
    import matplotlib.pyplot as plt

    label = [a.key + (f" ({key_unit(a.key)})" if key_unit(a.key) else "") for a in axes]
    margin = np.where(np.isfinite(feas.margin), feas.margin, np.nan)
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    if len(axes) == 1:
        ax.plot(feas.values[:, 0], margin, "o-")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel(label[0])
        ax.set_ylabel("margin 1 - demand / limit")
    else:
        shape = tuple(len(a.grid()) for a in axes)
        X, Y, M = _on_grid(shape, feas.values, (margin, np.min))
        lim = np.nanmax(np.abs(M)) if np.isfinite(M).any() else 1.0
        im = ax.pcolormesh(X, Y, M, cmap="RdYlGn", vmin=-lim, vmax=lim, shading="nearest")
        if np.nanmin(M) < 0 < np.nanmax(M):
            ax.contour(X, Y, M, levels=[0.0], colors="k", linewidths=2.0)
        fig.colorbar(im, ax=ax, label="margin 1 - demand / limit")
        ax.set_xlabel(label[0])
        ax.set_ylabel(label[1])
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return fig


def warn_outside(gains, cfg: dict, spec: SweepSpec | None = None, values=None):
    """Warn (``AraNotice``, one line) when the scenario, or any lane of a sweep (``spec`` and
    its ``values``), lies outside the envelope of the tuned.json ``gains`` (a path or a
    document; None: nothing to check). Returns each lane's ``inside`` (None without an
    envelope)."""
    if gains is None:
        return None
    from ..config.gains import load_gains

    doc = gains if isinstance(gains, dict) else load_gains(gains)
    inside, message = envelope_check(doc, cfg, spec, values)
    if message:
        warnings.warn(message, AraNotice, stacklevel=2)
    return inside


def _envelope_spec(raw: dict, cfg: dict, args) -> SweepSpec:
    """The axes ``ara-jax envelope`` maps: ``--axis`` if given, else ``[tune.envelope]`` (or
    the training ranges), else ``[sweep]``'s axes."""
    from ..config.sweep import parse_sweep
    from ..config.tune import ENVELOPE_NUM, envelope_of, parse_envelope, parse_tune

    num = args.num
    given = {"num": num} if num is not None else {}
    if args.axis:
        axes = {}
        for text in args.axis:
            key, _, rng = text.partition("=")
            parts = rng.split(":")
            try:
                start, stop = float(parts[0]), float(parts[1])
                n = int(parts[2]) if len(parts) > 2 else (num or ENVELOPE_NUM)
            except (ValueError, IndexError):
                raise ConfigError(
                    f"--axis: expected KEY=START:STOP or KEY=START:STOP:NUM, got {text!r}"
                ) from None
            axes[key.strip()] = {"start": start, "stop": stop, "num": n}
        return parse_envelope({"axes": axes, **given}, SweepSpec(axes=()), cfg)
    if "tune" in raw:
        spec = parse_tune(raw, cfg).envelope
        if spec is not None:
            if num is not None and "envelope" not in raw["tune"]:
                spec = envelope_of(spec, num)
            return spec
    if "sweep" in raw:
        spec = envelope_of(parse_sweep(raw, cfg), num or 9)
        if spec is not None:
            return spec
    raise ConfigError(
        "--axis: the config has no [tune] or [sweep] axes to map; name one, e.g. "
        "--axis plant.payload_mass=0:3"
    )


def run_envelope_command(args, progress=print) -> int:
    """``ara-jax envelope CONFIG``: the feasible envelope over the config's axes, printed (each
    axis's feasible range along the others' grid) and written (envelope.csv, envelope.png)."""
    from ..config.load import load_raw
    from ..config.schema import resolve

    if args.num is not None and args.num < 2:
        raise ConfigError(f"--num: expected an integer >= 2, got {args.num}")
    raw = load_raw(args.config, args.set or (), args.gains)
    cfg = resolve(raw)
    spec = _envelope_spec(raw, cfg, args)
    out = prepare_out_dir(args.out, force=getattr(args, "force", False))
    progress(
        f"envelope: {spec.size} scenarios ("
        + " x ".join(f"{a.key} {a.start:g}-{a.stop:g} ({a.num})" for a in spec.axes)
        + f") -> {out}/"
    )
    feas = feasible_grid(
        sweep_base(cfg, spec), sweep_axes(cfg, spec, "envelope"), spec.values(), sim_settings(cfg)
    )
    header = [a.key for a in spec.axes] + [f"demand_{n}" for n in feas.names]
    header += [f"limit_{n}" for n in feas.names] + ["margin", "feasible"]
    rows = [
        [*feas.values[i], *feas.demand[i], *feas.limit[i], feas.margin[i], bool(feas.feasible[i])]
        for i in range(len(feas.values))
    ]
    write_csv(out / "envelope.csv", header, rows)
    limits = ", ".join(
        f"{n} {'unlimited' if not np.isfinite(feas.limit[:, k]).any() else f'{feas.limit[0, k]:g}'}"
        for k, n in enumerate(feas.names)
    )
    progress(
        f"feasible: {int(feas.feasible.sum())} of {len(feas.feasible)} scenarios "
        f"({100 * feas.feasible.mean():.0f}%); limits: {limits}"
    )
    for line in _ranges(feas, spec):
        progress(line)
    title = "Feasible envelope: where following the reference stays within the limits"
    save_figure(plot_feasibility(feas, spec.axes, title), out / "envelope.png")
    progress(f"wrote {out}/envelope.csv and {out}/envelope.png")
    return 0


def _ranges(feas, spec: SweepSpec) -> list[str]:
    """Text lines: along the first axis, at each of its values, the feasible range of the
    second (one axis: the feasible range of it)."""
    axes = spec.axes
    u = [f" {key_unit(a.key)}" if key_unit(a.key) else "" for a in axes]
    if len(axes) == 1:
        x = feas.values[feas.feasible, 0]
        what = f"{x.min():g}-{x.max():g}{u[0]}" if x.size else "none"
        return [f"  {axes[0].key} feasible over {what}"]
    lines = [f"  {axes[0].key}{u[0]:6s}  feasible {axes[1].key}{u[1]}"]
    for x in axes[0].grid():
        sel = np.isclose(feas.values[:, 0], x)
        ok = feas.values[sel & feas.feasible, 1]
        what = f"{ok.min():g} to {ok.max():g}" if ok.size else "none"
        lines.append(f"  {x:<10.4g}  {what}")
    return lines
