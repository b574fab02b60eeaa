"""``ara-jax sweep CONFIG``."""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .._errors import AraNotice, ConfigError
from .._version import __version__
from ..batch.run import STATUS, ChunkStore, SweepResult, rate_text, run_batch
from ..config.free import config_loop
from ..config.load import load_raw
from ..config.schema import apply_override, key_unit, resolve, sim_settings
from ..config.sweep import (
    SweepSpec,
    check_p_axes,
    check_sweep,
    config_hash,
    sweep_axes,
    sweep_base,
)
from ..io.files import mark_out_dir, prepare_out_dir, save_figure, write_csv, write_json, write_npz
from ..sim.free_metrics import FREE_METRIC_UNITS
from ..sim.loops import LOOPS
from ..sim.simulate import METRIC_NAMES, METRIC_UNITS
from .run import config_jsonable

__all__ = [
    "run_sweep",
    "run_structured_sweep",
    "results_table",
    "results_units",
    "write_results",
    "run_sweep_command",
    "sweep_plots",
    "sweep_summary",
]


def run_sweep(
    cfg: dict,
    spec: SweepSpec,
    out_dir: str | Path | None = None,
    progress: bool = True,
    mesh_devices=None,
    on_chunk=None,
    threads: int | None = None,
    columns: dict[str, np.ndarray] | None = None,
) -> SweepResult:
    """Run a sweep; with ``out_dir`` it is resumable and writes results.csv and manifest.json
    (``columns``: more columns of results.csv, a value a scenario, after its own).

    ``on_chunk(index, computed)``, if given, is called after each chunk computed by this call
    (and written, with ``out_dir``): ``index`` of the chunk, ``computed`` so far. An exception
    it raises stops the sweep there; a later call with the same ``out_dir`` resumes.

    ``threads``: host threads per device (:func:`~ara_jax.batch.run_batch`); default one per
    CPU this process may use. The results do not depend on it, bit for bit."""
    res = sweep_config(cfg, spec, out_dir, progress, mesh_devices, on_chunk, threads)
    _write_unless_finished(res, cfg, spec, mesh_devices, columns)
    return res


def _write_unless_finished(res: SweepResult, cfg, spec: SweepSpec, mesh_devices, columns=None):
    """results.csv and manifest.json of a sweep with an ``out_dir`` (the writing process only);
    a re-run of a finished sweep leaves them (and their timing) alone."""
    out_dir = res.out_dir
    if out_dir is None or jax.process_index() != 0:
        return
    if res.chunks_computed == 0 and (out_dir / "manifest.json").exists():
        return
    devices = mesh_devices if mesh_devices is not None else jax.devices()
    write_results(out_dir, cfg, spec, res, devices, __version__, config_hash(cfg, spec), columns)


def _metric_unit(name: str) -> str:
    return FREE_METRIC_UNITS.get(name) or METRIC_UNITS[name]


def _columns(res: SweepResult) -> list[tuple[str, str, int | None]]:
    """``(column, metric, joint index or None)`` for each metric column of results.csv: a
    joint's metric a column per joint (``_1``, ``_2``: 1-based), the whole robot's one."""
    cols = []
    for name in res.metric_names:  # the loop's that ran it
        if np.ndim(res.metrics[name]) == 2:
            cols += [(f"{name}_{j + 1}", name, j) for j in range(res.metrics[name].shape[1])]
        else:
            cols.append((name, name, None))
    return cols


def results_table(
    spec: SweepSpec, res: SweepResult, columns: dict[str, np.ndarray] | None = None
) -> tuple[list[str], list[list[Any]]]:
    """results.csv's header and rows: the index, the structural and numeric axes' values, the
    metrics (a column per joint of a joint metric), ``t_diverged``, ``status``, then
    ``columns`` (name -> a value a scenario: ``in_envelope`` with gains that have one)."""
    labels = res.labels or {}
    columns = columns or {}
    cols = _columns(res)
    header = ["index"] + [a.key for a in spec.structure] + [a.key for a in spec.axes]
    header += [c for c, _, _ in cols] + ["t_diverged", "status", *columns]
    rows = []
    m = res.metrics
    for i in range(res.values.shape[0]):
        row: list[Any] = [i, *(labels[a.key][i] for a in spec.structure), *res.values[i].tolist()]
        row += [float(m[name][i] if j is None else m[name][i, j]) for _, name, j in cols]
        row += [float(m["t_diverged"][i]), res.status[i]]
        row += [_cell(v[i]) for v in columns.values()]
        rows.append(row)
    return header, rows


def _cell(v):
    return bool(v) if isinstance(v, (bool, np.bool_)) else v


def results_units(spec: SweepSpec, res: SweepResult | None = None) -> dict[str, str]:
    """The unit of every results.csv column ("" for a count, a status or a unitless key); a
    prescribed base's metrics unless ``res`` (a free base's) says otherwise."""
    units = {"index": ""}
    units.update({a.key: "" for a in spec.structure})
    units.update({a.key: key_unit(a.key) for a in spec.axes})
    if res is None:
        for name in METRIC_NAMES:
            units[f"{name}_1"] = units[f"{name}_2"] = METRIC_UNITS[name]
    else:
        units.update({c: _metric_unit(name) for c, name, _ in _columns(res)})
    units.update(t_diverged="s", status="")
    return units


def write_results(
    out_dir: Path, cfg, spec: SweepSpec, res: SweepResult, devices, version, h, columns=None
):
    header, rows = results_table(spec, res, columns)
    write_csv(out_dir / "results.csv", header, rows)
    counts = {s: res.status.count(s) for s in STATUS}
    write_json(
        out_dir / "manifest.json",
        {
            "config": config_jsonable(cfg),
            "sweep": spec.to_json(),
            "config_sha256": h,
            "scenarios": int(res.values.shape[0]),
            "precision": cfg["sim.precision"],
            "group_width": config_loop(cfg).group_lanes,
            "status_counts": counts,
            "units": {**results_units(spec, res), **dict.fromkeys(columns or {}, "")},
            "versions": {"ara_jax": version, "jax": jax.__version__, "numpy": np.__version__},
            "devices": [str(d) for d in devices],
            "processes": jax.process_count(),
            # Results are the same bit for bit under the same jaxlib and XLA flags.
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "chunks": {"computed": res.chunks_computed, "skipped": res.chunks_skipped},
            # Timing of the work this run did (a resumed run: its chunks only, not the skipped).
            "wall_s": res.wall_s,
            "scenarios_per_s": res.scenarios_per_s,
            "trajectory_steps_per_s": res.scenarios_per_s * sim_settings(cfg).n_steps,
        },
    )
    if res.trajectories is not None:
        k = res.trajectories["t"].shape[0]
        write_npz(out_dir / "trajectories.npz", {"values": res.values[:k], **res.trajectories})


def run_structured_sweep(
    raw: dict,
    spec: SweepSpec,
    out_dir: str | Path | None = None,
    progress: bool = True,
    mesh_devices=None,
    on_chunk=None,
    threads: int | None = None,
    columns: dict[str, np.ndarray] | None = None,
) -> SweepResult:
    """A sweep whose axes may be structural (``spec.structure``: the controller's kind, a sign,
    the solver): each combination of their values is resolved from ``raw`` and run as its own
    sweep of the numeric axes (its own compiled program, resumable in ``out_dir/parts/NN``),
    and the rows come together in one results.csv, a column per structural key, the
    combinations outermost in the order given. Without structural axes, :func:`run_sweep`.
    ``columns``: more columns of results.csv (:func:`run_sweep`), a value a row."""
    if not spec.structure:
        return run_sweep(
            resolve(raw), spec, out_dir, progress, mesh_devices, on_chunk, threads, columns
        )
    out_dir = Path(out_dir) if out_dir is not None else None
    writer = jax.process_index() == 0
    if out_dir is not None and writer:
        mark_out_dir(out_dir)
    numeric = spec.numeric()
    combos = spec.combinations()
    parts: list[SweepResult] = []
    for k, combo in enumerate(combos):
        r = raw
        for ax, v in zip(spec.structure, combo):
            r = apply_override(r, ax.key, v)
        cfg_k = resolve(r)
        if progress and writer:
            said = ", ".join(f"{a.key} = {v}" for a, v in zip(spec.structure, combo))
            print(f"[{k + 1}/{len(combos)}] {said}", file=sys.stderr, flush=True)
        sub = out_dir / "parts" / f"{k:02d}" if out_dir is not None else None
        parts.append(run_sweep(cfg_k, numeric, sub, progress, mesh_devices, on_chunk, threads))
    n = numeric.numeric_size
    labels = {a.key: [c[i] for c in combos for _ in range(n)] for i, a in enumerate(spec.structure)}
    metrics = {k: np.concatenate([p.metrics[k] for p in parts]) for k in parts[0].metrics}
    n_done = [p.scenarios_computed for p in parts]
    busy = sum(d / p.scenarios_per_s for d, p in zip(n_done, parts) if d and p.scenarios_per_s)
    res = SweepResult(
        values=np.concatenate([p.values for p in parts]),
        metrics=metrics,
        status=[s for p in parts for s in p.status],
        wall_s=sum(p.wall_s for p in parts),
        scenarios_per_s=sum(n_done) / busy if busy > 0 else 0.0,
        trajectories=None,
        out_dir=out_dir,
        chunks_computed=sum(p.chunks_computed for p in parts),
        chunks_skipped=sum(p.chunks_skipped for p in parts),
        labels=labels,
        parts=parts,
        scenarios_computed=sum(n_done),
        metric_names=parts[0].metric_names,
    )
    if out_dir is not None:
        _write_unless_finished(res, resolve(raw), spec, mesh_devices, columns)
    return res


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
    # CPU devices need a collectives backend across processes (GPUs bring their own).
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coord, num_processes=nproc, process_id=pid)


def _series(res: SweepResult, metric: str) -> list[tuple[str, np.ndarray]]:
    """``(column name, values (n,))`` of ``metric``: a column per joint of a joint metric, one
    of the whole robot's."""
    v = np.asarray(res.metrics[metric])
    if v.ndim == 2:
        return [(f"{metric}_{j + 1}", v[:, j]) for j in range(v.shape[1])]
    return [(metric, v)]


def sweep_plots(out_dir: Path, spec, res, metric="rms_error_settled") -> list[Path]:
    """The figures of a finished sweep for one metric (each joint of a joint metric): a grid
    sweep gets the metric against its first axis (a line per value of the second) and, with two
    axes or more, a heatmap of the first two; a random one a scatter over its first two axes. A
    structural sweep gets these for each combination of its structural values, the combination
    in the title and the file name, and ``METRIC_side_by_side.png``: every combination in one
    figure."""
    if spec.structure and res.parts:
        written, panels = [], {}
        for combo, part in zip(spec.combinations(), res.parts):
            said = ", ".join(f"{a.key} = {v}" for a, v in zip(spec.structure, combo))
            tag = "_" + _safe("_".join(f"{a.key}={v}" for a, v in zip(spec.structure, combo)))
            written += _plots(out_dir, spec.numeric(), part, metric, said, tag)
            ok = np.asarray([s == "ok" for s in part.status])
            for col, y in _series(part, metric):
                panels.setdefault(col, []).append((said, part.values, np.where(ok, y, np.nan), ok))
        if spec.axes:
            from ..config.schema import key_unit
            from .sweep_plots import plot_side_by_side

            names = [a.key for a in spec.axes]
            for col, panel in panels.items():
                fig = plot_side_by_side(
                    panel,
                    names,
                    metric=col,
                    units=[key_unit(k) for k in names],
                    metric_unit=_metric_unit(metric),
                    grid=spec.mode == "grid",
                )
                written.append(save_figure(fig, out_dir / f"{col}_side_by_side.png"))
        return written
    return _plots(out_dir, spec, res, metric)


def _plots(out_dir: Path, spec, res, metric, said: str = "", tag: str = "") -> list[Path]:
    from ..config.schema import key_unit
    from .sweep_plots import plot_heatmap, plot_metric_lines, plot_scatter

    if not spec.axes:
        return []
    names = [a.key for a in spec.axes]
    units = [key_unit(k) for k in names]
    unit = _metric_unit(metric)
    ok = np.asarray([s == "ok" for s in res.status])
    written = []
    for m, y in _series(res, metric):
        y = np.where(ok, y, np.nan)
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
    counts = ", ".join(f"{res.status.count(s)} {s}" for s in STATUS)
    if res.chunks_computed == 0:
        return (
            f"already finished: {n} scenarios ({counts}); results.csv and manifest.json "
            f"in {out}/ left as they were"
        )
    done = f"{res.chunks_computed} chunks computed in {res.wall_s:.1f} s"
    done += f" ({rate_text(res.scenarios_per_s)} scenarios/s)"
    if res.chunks_skipped:
        done += f", {res.chunks_skipped} skipped (finished by an earlier run)"
    return f"done: {n} scenarios ({counts}); {done}; results in {out}/results.csv"


def _safe(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in s)


#: The figures a sweep draws without ``--metric``: the arm's settled error on a prescribed
#: base; on a free base the whole robot's headline metrics, the end effector's settled error
#: and the body's largest tilt.
DEFAULT_PLOTS = {
    "prescribed": ("rms_error_settled",),
    "coupled": ("ee_error_rms_settled", "tilt_max"),
}


def run_sweep_command(args, progress=print) -> int:
    _init_distributed(args)
    metric = getattr(args, "metric", None)
    every = dict.fromkeys(n for loop in LOOPS.values() for n in loop.metric_names)
    if metric is not None and metric not in every:
        raise ConfigError(f"--metric: expected one of {', '.join(every)}, got {metric!r}")
    threads = getattr(args, "threads", None)
    if threads is not None and threads < 1:
        raise ConfigError(f"--threads: expected an integer >= 1, got {threads}")
    raw = load_raw(args.config, args.set or (), args.gains)
    cfg, spec = check_sweep(raw)  # every problem, before anything is computed or written
    loop = config_loop(cfg)
    if metric is not None and metric not in loop.metric_names:
        raise ConfigError(
            f"--metric: base.motion = {cfg['base.motion']!r} reports "
            f"{', '.join(loop.metric_names)}; got {metric!r}"
        )
    out = prepare_out_dir(args.out, force=getattr(args, "force", False))
    if jax.process_index() == 0:
        progress(
            f"sweep: {spec.size} scenarios ({spec.mode}"
            + (f", {len(spec.combinations())} structural combinations" if spec.structure else "")
            + f"), chunks of {spec.chunk_size}, "
            f"{len(jax.devices())} device(s), {jax.process_count()} process(es) -> {out}/"
        )
    if jax.process_index() == 0:
        from .run import feasibility_warning

        message = feasibility_warning(cfg)
        if message:  # checked on the config's own values; the sweep's scenarios vary them
            warnings.warn(f"{message} (at the config's own values)", AraNotice, stacklevel=2)
    columns = None
    if jax.process_index() == 0 and args.gains:
        from .envelope import warn_outside

        numeric = spec.numeric()
        inside = warn_outside(args.gains, cfg, numeric, numeric.values())
        if inside is not None:  # every structural combination runs the same numeric lanes
            columns = {"in_envelope": np.tile(inside, len(spec.combinations()))}
    res = run_structured_sweep(
        raw, spec, out, threads=getattr(args, "threads", None), columns=columns
    )
    if jax.process_index() == 0:
        if not args.no_plots:
            for name in (metric,) if metric is not None else DEFAULT_PLOTS[loop.name]:
                sweep_plots(out, spec, res, name)
        progress(sweep_summary(res, out))
    return 0


def sweep_config(
    cfg: dict,
    spec: SweepSpec,
    out_dir=None,
    progress: bool = True,
    mesh_devices=None,
    on_chunk=None,
    threads: int | None = None,
    table: str = "sweep",
    params=None,
) -> SweepResult:
    """The numeric sweep ``spec`` of a resolved config, run by :func:`~ara_jax.batch.run_batch`;
    with ``out_dir`` resumable from its chunk files (results.csv is :func:`run_sweep`'s).
    ``params``: the tree the scenarios start from, if not the config's (tuned values)."""
    values = spec.values()
    check_p_axes(cfg, spec, values)
    store = None
    if out_dir is not None:
        out_dir = mark_out_dir(out_dir) if jax.process_index() == 0 else Path(out_dir)
        store = ChunkStore(out_dir, config_hash(cfg, spec))
    return run_batch(
        sweep_base(cfg, spec, params),
        sweep_axes(cfg, spec, table),
        values,
        sim_settings(cfg),
        chunk_size=spec.chunk_size,
        store=store,
        progress=progress,
        mesh_devices=mesh_devices,
        on_chunk=on_chunk,
        threads=threads,
        save_trajectories=spec.save_trajectories,
    )
