"""Running one resolved config: what ``ara-jax simulate`` does once the config is loaded,
callable from Python::

    import ara_jax
    cfg = ara_jax.load_config("experiments/configs/paper_7_2.toml", ["plant.payload_mass=1.0"])
    result = ara_jax.run(cfg)
    result.metrics["rms_error_settled"]   # [joint 1, joint 2]

(the configuration layer parses and builds; running is the app's).
"""

from __future__ import annotations

import time
import warnings
from typing import Any, NamedTuple

import jax
import numpy as np

from .._errors import AraNotice
from ..config.build import build_scenario
from ..config.load import config_dtype
from ..config.schema import sim_settings
from ..sim.params import build
from ..sim.simulate import (
    DIAGNOSTIC_NAMES,
    METRIC_NAMES,
    METRIC_UNITS,
    SimOutput,
    reference_peak_torque,
    simulate,
)

__all__ = [
    "RunResult",
    "run",
    "feasibility",
    "metrics_dict",
    "trajectory_dict",
    "trajectory_table",
    "config_jsonable",
    "RUN_METRIC_UNITS",
]

#: The unit of every entry of a run's metrics (metrics.json, what ``simulate`` prints): the
#: loop's metrics and ``reference_peak_torque``, which :func:`run` adds.
RUN_METRIC_UNITS = {**METRIC_UNITS, "reference_peak_torque": "N m"}


class RunResult(NamedTuple):
    metrics: dict[str, Any]
    trajectory: dict[str, np.ndarray] | None
    wall_s: float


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


def trajectory_table(
    traj: dict[str, np.ndarray], save_dt: float | None = None
) -> tuple[list[str], np.ndarray]:
    """trajectory.csv: t, q_1, q_2, dq_1, dq_2, qd_1, qd_2, e_1, e_2, tau_1, tau_2, the first
    seven diagnostics, dqd_1, dqd_2, then weight_norm (columns added later go last). The table
    keeps the run's dtype: a float32 run's values are written with float32's digits. With
    ``save_dt`` (s) the time column is the nominal save time ``k save_dt`` where the solver's own
    clock is within rounding of it (float32's reads 0.030000001 at 0.03 s)."""
    e = traj["qd"] - traj["q"]
    t = np.asarray(traj["t"])
    if save_dt:
        t64 = t.astype(np.float64)
        nominal = np.round(np.round(t64 / save_dt) * save_dt, 12)
        t = np.where(np.abs(t64 - nominal) <= 1e-3 * save_dt, nominal, t64).astype(t.dtype)
    cols = [t[:, None], traj["q"], traj["dq"], traj["qd"], e, traj["tau"]]
    header = ["t", "q_1", "q_2", "dq_1", "dq_2", "qd_1", "qd_2", "e_1", "e_2", "tau_1", "tau_2"]
    diag = traj["diagnostics"]
    cols.append(diag[:, :7])
    header += list(DIAGNOSTIC_NAMES[:7])
    cols.append(traj["dqd"])
    header += ["dqd_1", "dqd_2"]
    cols.append(diag[:, 7:])
    header += list(DIAGNOSTIC_NAMES[7:])
    cols = [np.asarray(c) for c in cols]
    dtype = np.result_type(*cols)
    dtype = dtype if dtype in (np.float32, np.float64) else np.float64
    return header, np.concatenate([c.astype(dtype) for c in cols], axis=1)


_PEAK = jax.jit(reference_peak_torque, static_argnums=(1,))


def feasibility(cfg: dict, scenario=None) -> tuple[list[float], str | None]:
    """``(reference_peak_torque, warning)`` of a resolved config: the peak torque (per joint,
    N m) that following its reference demands (the true plant's inverse dynamics plus the
    disturbance, :func:`~ara_jax.sim.required_torque`), and a one-line warning when it
    exceeds ``actuator.tau_max`` (else None). ``scenario``: the config's, if already built."""
    if scenario is None:
        scenario = build_scenario(cfg, config_dtype(cfg))
    peak = np.asarray(_PEAK(scenario, sim_settings(cfg)), float)
    tau_max = cfg.get("actuator.tau_max")
    message = None
    if tau_max is not None and np.any(peak > np.asarray(tau_max)):
        over = [f"joint {k + 1}" for k in range(2) if peak[k] > tau_max[k]]
        message = (
            f"actuator.tau_max: following the reference needs up to "
            f"[{peak[0]:.1f}, {peak[1]:.1f}] N m (inverse dynamics of the plant plus the "
            f"disturbance), above the limit {np.asarray(tau_max).tolist()} on "
            f"{' and '.join(over)}: no controller can follow it there"
        )
    return [float(x) for x in peak], message


_SIMULATE = jax.jit(simulate, static_argnums=(1, 2))


def run(cfg: dict, save_trajectory: bool = True, params=None) -> RunResult:
    """Simulate one resolved config (or the tree ``params`` of its structure, with other values:
    tuned gains). Warns (``AraNotice``) before the run when the reference needs more torque
    than ``actuator.tau_max``; metrics include ``reference_peak_torque``."""
    dtype = config_dtype(cfg)
    scenario = build_scenario(cfg, dtype) if params is None else build(params, dtype)
    settings = sim_settings(cfg)
    peak, message = feasibility(cfg, scenario)
    if message:
        warnings.warn(message, AraNotice, stacklevel=2)
    t0 = time.perf_counter()
    out: SimOutput = _SIMULATE(scenario, settings, save_trajectory)
    out = jax.block_until_ready(out)
    wall = time.perf_counter() - t0
    traj = trajectory_dict(out.trajectory) if out.trajectory is not None else None
    metrics = metrics_dict(out.metrics)
    metrics["reference_peak_torque"] = peak
    return RunResult(metrics, traj, wall)


def config_jsonable(cfg: dict) -> dict:
    from ..io.files import to_jsonable

    return {k: to_jsonable(v) for k, v in sorted(cfg.items())}
