"""High-level runs: load a config (file, overrides, gains), simulate it, and write the results.

This is what ``ara-jax simulate`` does, callable from Python::

    import ara_jax
    cfg = ara_jax.load_config("experiments/configs/paper_7_2.toml", ["plant.payload_mass=1.0"])
    result = ara_jax.run(cfg)
    result.metrics["rms_error_settled"]   # [joint 1, joint 2]
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import AraNotice, ConfigError
from .config.build import build_scenario
from .config.schema import (
    DEFAULT_CONFIG,
    SCHEMA,
    _suggest,
    apply_override,
    load_toml,
    parse_override,
    resolve,
    sim_settings,
)
from .simulation.simulate import (
    DIAGNOSTIC_NAMES,
    METRIC_NAMES,
    METRIC_UNITS,
    SimOutput,
    simulate,
)

__all__ = [
    "load_config",
    "load_raw",
    "config_dtype",
    "run",
    "RunResult",
    "metrics_dict",
    "trajectory_dict",
    "trajectory_table",
    "write_run",
]

_SIMULATE = jax.jit(simulate, static_argnums=(1, 2))


class RunResult(NamedTuple):
    metrics: dict[str, Any]
    trajectory: dict[str, np.ndarray] | None
    wall_s: float


def _kind(raw: dict) -> str:
    return raw.get("controller", {}).get("kind", DEFAULT_CONFIG["controller"]["kind"])


def _axis_kinds(raw: dict) -> set[str]:
    """The controller kinds a sweep's structural ``controller.kind`` axis runs, if it has one."""
    sweep = raw.get("sweep")
    axes = sweep.get("axes") if isinstance(sweep, dict) else None
    axis = axes.get("controller.kind") if isinstance(axes, dict) else None
    values = axis.get("values") if isinstance(axis, dict) else None
    return {v for v in values if isinstance(v, str)} if isinstance(values, list) else set()


def load_raw(path: str | Path | None = None, overrides: Sequence[str] = (), gains=None) -> dict:
    """The raw nested config from a TOML file (or the defaults), ``--set`` overrides and gains."""
    raw = load_toml(path) if path else {}
    problems = []
    for text in overrides:
        key, value = parse_override(text)
        base_key = key.split("[", 1)[0]
        top = base_key.split(".")[0]
        if base_key not in SCHEMA and top not in ("sweep", "tune"):
            problems.append(f"{base_key}: unknown key{_suggest(base_key)}")
            continue
        raw = apply_override(raw, key, value)
    kind = _kind(raw)
    kinds = {kind} | _axis_kinds(raw)  # every kind this config runs
    for text in overrides:
        key = parse_override(text)[0].split("[", 1)[0]
        if key.startswith("controller.rbf.") and "adaptive_rbf" not in kinds:
            problems.append(
                f"{key}: only the adaptive_rbf controller reads it, and controller.kind is "
                f"{kind!r} (set controller.kind='adaptive_rbf' too, or drop this --set)"
            )
    if problems:
        raise ConfigError(problems)
    if gains is not None:
        from .tuning.gains import apply_gains, load_gains

        doc = load_gains(gains) if not isinstance(gains, dict) else gains
        new_kind = doc["controller"]["kind"]
        if new_kind != kind:
            warnings.warn(
                f"--gains: the gains are of controller.kind {new_kind!r}, which replaces the "
                f"config's {kind!r}",
                AraNotice,
                stacklevel=2,
            )
        raw = apply_gains(raw, doc)
    kind = _kind(raw)
    kinds = {kind} | _axis_kinds(raw)
    if "adaptive_rbf" not in kinds and raw.get("controller", {}).get("rbf"):
        warnings.warn(
            f"controller.rbf: unused, controller.kind is {kind!r} (only adaptive_rbf reads it)",
            AraNotice,
            stacklevel=2,
        )
    return raw


def load_config(path=None, overrides: Sequence[str] = (), gains=None) -> dict:
    """Resolve a config: file (or the embedded defaults), overrides, then tuned gains."""
    return resolve(load_raw(path, overrides, gains))


def config_dtype(cfg: dict):
    """The dtype a config's arrays are built in: float64 at ``sim.precision = "float64"``, else
    float32 (x64 is enabled once, when ``ara_jax`` is imported; nothing here changes it)."""
    return jnp.float64 if cfg["sim.precision"] == "float64" else jnp.float32


def metrics_dict(metrics) -> dict[str, Any]:
    """Metrics as plain Python: each metric a [joint 1, joint 2] list (None where diverged)."""
    out = {}
    for name in METRIC_NAMES:
        v = np.asarray(getattr(metrics, name), dtype=float)
        out[name] = [None if not np.isfinite(x) else float(x) for x in v]
    out["diverged"] = bool(np.asarray(metrics.diverged))
    out["nonfinite"] = bool(np.asarray(metrics.nonfinite))
    td = float(np.asarray(metrics.t_diverged))
    out["t_diverged"] = td if np.isfinite(td) else None
    return out


def trajectory_dict(traj) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in traj._asdict().items()}


def trajectory_table(traj: dict[str, np.ndarray]) -> tuple[list[str], np.ndarray]:
    """trajectory.csv: t, q_1, q_2, dq_1, dq_2, qd_1, qd_2, e_1, e_2, tau_1, tau_2, diagnostics,
    then dqd_1, dqd_2."""
    e = traj["qd"] - traj["q"]
    cols = [traj["t"][:, None], traj["q"], traj["dq"], traj["qd"], e, traj["tau"]]
    header = ["t", "q_1", "q_2", "dq_1", "dq_2", "qd_1", "qd_2", "e_1", "e_2", "tau_1", "tau_2"]
    cols.append(traj["diagnostics"])
    header += list(DIAGNOSTIC_NAMES)
    cols.append(traj["dqd"])
    header += ["dqd_1", "dqd_2"]
    return header, np.concatenate([np.asarray(c, dtype=float) for c in cols], axis=1)


def run(cfg: dict, save_trajectory: bool = True) -> RunResult:
    """Simulate one resolved config."""
    dtype = config_dtype(cfg)
    scenario = build_scenario(cfg, dtype)
    settings = sim_settings(cfg)
    t0 = time.perf_counter()
    out: SimOutput = _SIMULATE(scenario, settings, save_trajectory)
    out = jax.block_until_ready(out)
    wall = time.perf_counter() - t0
    traj = trajectory_dict(out.trajectory) if out.trajectory is not None else None
    return RunResult(metrics_dict(out.metrics), traj, wall)


def write_run(out_dir: str | Path, cfg: dict, result: RunResult, title: str = "") -> list[Path]:
    """Write metrics.json, trajectory.csv, config.json and the figures of one run."""
    from ._version import __version__
    from .io.files import mark_out_dir, save_figure, write_csv, write_json
    from .plots import figures as figs

    out_dir = mark_out_dir(out_dir)
    written = []
    meta = {
        "ara_jax_version": __version__,
        "controller": cfg["controller.kind"],
        "plant": cfg["plant.model"],
        "solver": cfg["sim.solver"],
        "precision": cfg["sim.precision"],
        "dt": cfg["sim.dt"],
        "t_final": cfg["sim.t_final"],
        "settle_time": cfg["sim.settle_time"],
        "wall_s": result.wall_s,
    }
    units = {k: METRIC_UNITS[k] for k in (*METRIC_NAMES, "t_diverged")}
    doc = {**result.metrics, "units": units, "run": meta}
    written.append(write_json(out_dir / "metrics.json", doc))
    written.append(write_json(out_dir / "config.json", config_jsonable(cfg)))
    if result.trajectory is not None:
        header, table = trajectory_table(result.trajectory)
        written.append(write_csv(out_dir / "trajectory.csv", header, table))
        tr = result.trajectory
        st = float(cfg["sim.settle_time"])
        label = title or f"{cfg['controller.kind']} on {cfg['plant.model']} plant"
        written.append(
            save_figure(figs.plot_states(tr, f"States: {label}", st), out_dir / "states.png")
        )
        written.append(
            save_figure(figs.plot_torques(tr, f"Torques: {label}"), out_dir / "torques.png")
        )
        written.append(
            save_figure(figs.plot_estimates(tr, f"Estimates: {label}"), out_dir / "estimates.png")
        )
        written.append(
            save_figure(figs.plot_errors({label: tr}, settle_time=st), out_dir / "errors.png")
        )
    return written


def config_jsonable(cfg: dict) -> dict:
    from .io.files import to_jsonable

    return {k: to_jsonable(v) for k, v in sorted(cfg.items())}
