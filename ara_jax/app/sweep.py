"""``ara-jax sweep CONFIG``."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from .._errors import AraNotice, ConfigError
from ..batch.spec import parse_sweep
from ..config.load import load_raw
from ..config.schema import resolve
from ..io.files import prepare_out_dir, save_figure

__all__ = ["run_sweep_command", "sweep_plots", "sweep_summary"]


def _init_distributed(args) -> None:
    coord = args.coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS")
    nproc = args.num_processes or (
        int(os.environ["JAX_NUM_PROCESSES"]) if "JAX_NUM_PROCESSES" in os.environ else None
    )
    pid = (
        args.process_id
        if args.process_id is not None
        else (int(os.environ["JAX_PROCESS_ID"]) if "JAX_PROCESS_ID" in os.environ else None)
    )
    if coord is None and nproc is None:
        return
    import jax

    # CPU devices need a collectives backend across processes (GPUs bring their own).
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coord, num_processes=nproc, process_id=pid)


def sweep_plots(out_dir: Path, spec, res, metric="rms_error_settled") -> list[Path]:
    """The figures of a finished sweep for one metric (each joint): a grid sweep gets the metric
    against its first axis (a line per value of the second) and, with two axes or more, a
    heatmap of the first two; a random one a scatter over its first two axes. A structural sweep
    gets these for each combination of its structural values, the combination in the title and
    the file name."""
    if spec.structure and res.parts:
        written = []
        for combo, part in zip(spec.combinations(), res.parts):
            said = ", ".join(f"{a.key} = {v}" for a, v in zip(spec.structure, combo))
            tag = "_" + _safe("_".join(f"{a.key}={v}" for a, v in zip(spec.structure, combo)))
            written += _plots(out_dir, spec.numeric(), part, metric, said, tag)
        return written
    return _plots(out_dir, spec, res, metric)


def _plots(out_dir: Path, spec, res, metric, said: str = "", tag: str = "") -> list[Path]:
    from ..config.schema import key_unit
    from ..sim.simulate import METRIC_UNITS
    from .sweep_plots import plot_heatmap, plot_metric_lines, plot_scatter

    if not spec.axes:
        return []
    names = [a.key for a in spec.axes]
    units = [key_unit(k) for k in names]
    unit = METRIC_UNITS[metric]
    ok = np.asarray([s == "ok" for s in res.status])
    written = []
    for j in range(2):
        y = np.where(ok, res.metrics[metric][:, j], np.nan)
        m = f"{metric}_{j + 1}"
        kw = dict(metric=m, units=units, metric_unit=unit)
        if spec.mode != "grid":
            fig = plot_scatter(res.values, y, ok, names, **kw)
            _say(fig, said)
            written.append(save_figure(fig, out_dir / f"{m}_scatter{tag}.png"))
            continue
        fig = plot_metric_lines(res.values, y, ok, names, 0, 1 if len(names) > 1 else None, **kw)
        _say(fig, said)
        written.append(save_figure(fig, out_dir / f"{m}_vs_{_safe(names[0])}{tag}.png"))
        if len(names) > 1:
            fig = plot_heatmap(res.values, y, ok, names, 0, 1, **kw)
            _say(fig, said)
            written.append(save_figure(fig, out_dir / f"{m}_heatmap{tag}.png"))
    return written


def _say(fig, said: str) -> None:
    """A structural combination's values under the title."""
    if said:
        ax = fig.axes[0]
        ax.set_title(f"{ax.get_title()}\n{said}", fontsize=10)


def sweep_summary(res, out: Path) -> str:
    """The closing line of a sweep, in words."""
    n = len(res.status)
    counts = ", ".join(f"{res.status.count(s)} {s}" for s in ("ok", "diverged", "non-finite"))
    if res.chunks_computed == 0:
        return (
            f"already finished: {n} scenarios ({counts}); results.csv and manifest.json "
            f"in {out}/ left as they were"
        )
    done = f"{res.chunks_computed} chunks computed in {res.wall_s:.1f} s"
    done += f" ({res.scenarios_per_s:,.0f} scenarios/s)"
    if res.chunks_skipped:
        done += f", {res.chunks_skipped} skipped (finished by an earlier run)"
    return f"done: {n} scenarios ({counts}); {done}; results in {out}/results.csv"


def _safe(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in s)


def run_sweep_command(args, progress=print) -> int:
    _init_distributed(args)
    import jax

    from ..batch.run import run_structured_sweep
    from ..sim.simulate import METRIC_NAMES

    metric = getattr(args, "metric", "rms_error_settled")
    if metric not in METRIC_NAMES:
        raise ConfigError(f"--metric: expected one of {', '.join(METRIC_NAMES)}, got {metric!r}")
    threads = getattr(args, "threads", None)
    if threads is not None and threads < 1:
        raise ConfigError(f"--threads: expected an integer >= 1, got {threads}")
    raw = load_raw(args.config, args.set or (), args.gains)
    cfg = resolve(raw)
    spec = parse_sweep(raw, cfg)
    out = prepare_out_dir(args.out, force=getattr(args, "force", False))
    if jax.process_index() == 0:
        progress(
            f"sweep: {spec.size} scenarios ({spec.mode}"
            + (f", {len(spec.combinations())} structural combinations" if spec.structure else "")
            + f"), chunks of {spec.chunk_size}, "
            f"{len(jax.devices())} device(s), {jax.process_count()} process(es) -> {out}/"
        )
    if jax.process_index() == 0 and cfg.get("actuator.tau_max") is not None:
        from ..config.load import feasibility

        _, message = feasibility(cfg)
        if message:  # checked on the config's own values; the sweep's scenarios vary them
            warnings.warn(f"{message} (at the config's own values)", AraNotice, stacklevel=2)
    res = run_structured_sweep(raw, spec, out, threads=getattr(args, "threads", None))
    if jax.process_index() == 0:
        if not args.no_plots:
            sweep_plots(out, spec, res, metric)
        progress(sweep_summary(res, out))
    return 0
