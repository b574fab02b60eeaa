"""``ara-jax sweep CONFIG``."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..config.schema import resolve
from ..io.files import save_figure
from ..runner import load_raw
from .spec import parse_sweep

__all__ = ["run_sweep_command", "sweep_plots"]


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
    from .plots import plot_heatmap, plot_metric_lines

    if spec.mode != "grid" or not spec.axes:
        return []
    names = [a.key for a in spec.axes]
    ok = np.asarray([s == "ok" for s in res.status])
    written = []
    for j in range(2):
        y = np.where(ok, res.metrics[metric][:, j], np.nan)
        m = f"{metric}_{j + 1}"
        fig = plot_metric_lines(res.values, y, ok, names, 0, 1 if len(names) > 1 else None, m)
        written.append(save_figure(fig, out_dir / f"{m}_vs_{_safe(names[0])}.png"))
        if len(names) > 1:
            fig = plot_heatmap(res.values, y, ok, names, 0, 1, m)
            written.append(save_figure(fig, out_dir / f"{m}_heatmap.png"))
    return written


def _safe(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in s)


def run_sweep_command(args, progress=print) -> int:
    _init_distributed(args)
    import jax

    from .run import run_sweep

    raw = load_raw(args.config, args.set or (), args.gains)
    cfg = resolve(raw)
    spec = parse_sweep(raw, cfg)
    out = Path(args.out)
    if jax.process_index() == 0:
        progress(
            f"sweep: {spec.size} scenarios ({spec.mode}), chunks of {spec.chunk_size}, "
            f"{len(jax.devices())} device(s), {jax.process_count()} process(es) -> {out}/"
        )
    res = run_sweep(cfg, spec, out)
    if jax.process_index() == 0:
        if not args.no_plots:
            sweep_plots(out, spec, res)
        counts = {s: res.status.count(s) for s in ("ok", "diverged", "non-finite")}
        progress(
            f"done: {counts} in {res.wall_s:.1f} s "
            f"({res.scenarios_per_s:,.0f} scenarios/s); results in {out}/results.csv"
        )
    return 0
