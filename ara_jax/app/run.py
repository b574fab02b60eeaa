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
import jax.numpy as jnp
import numpy as np

from .._errors import AraNotice
from ..config.build import build_free_scenario, build_scenario
from ..config.free import config_loop
from ..config.load import config_dtype
from ..config.schema import sim_settings
from ..model.floating import arm_points
from ..model.rotation import euler_from_quat, quat_to_rotation
from ..sim.free_flight import free_outcome, reference_peaks
from ..sim.free_metrics import FREE_JOINT_METRICS, FREE_METRIC_UNITS
from ..sim.params import build, build_free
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
    "run_prescribed",
    "feasibility",
    "feasibility_warning",
    "metrics_dict",
    "trajectory_dict",
    "trajectory_table",
    "config_jsonable",
    "RUN_METRIC_UNITS",
    "FREE_RUN_METRIC_UNITS",
    "run_free",
    "free_feasibility",
    "free_samples",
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
    if "base_p" in traj:  # a free base: the body, then each rotor's thrust
        cols += [traj["base_p"], traj["base_quat"], traj["base_euler"], traj["thrust"]]
        header += ["base_x", "base_y", "base_z", "base_qw", "base_qx", "base_qy", "base_qz"]
        header += ["base_phi", "base_theta", "base_psi"]
        header += [f"thrust_{k + 1}" for k in range(traj["thrust"].shape[1])]
    cols = [np.asarray(c) for c in cols]
    dtype = np.result_type(*cols)
    dtype = dtype if dtype in (np.float32, np.float64) else np.float64
    return header, np.concatenate([c.astype(dtype) for c in cols], axis=1)


_PEAK = jax.jit(reference_peak_torque, static_argnums=(1,))


def feasibility(cfg: dict, scenario=None, programs=None) -> tuple[list[float], str | None]:
    """``(reference_peak_torque, warning)`` of a resolved config: the peak torque (per joint,
    N m) that following its reference demands (the true plant's inverse dynamics plus the
    disturbance, :func:`~ara_jax.sim.required_torque`), and a one-line warning when it
    exceeds ``actuator.tau_max`` (else None). ``scenario``: the config's, if already built;
    ``programs``: a :class:`~ara_jax.app._programs.ProgramCache` (the command's) to take the
    traced program from."""
    if scenario is None:
        scenario = build_scenario(cfg, config_dtype(cfg))
    settings = sim_settings(cfg)
    if programs is None:
        peak = np.asarray(_PEAK(scenario, settings), float)
    else:
        key = config_jsonable(cfg)
        peak = np.asarray(
            programs.call("reference_peak_torque", _PEAK, key, (settings,), scenario),
            float,
        )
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


def run(cfg: dict, save_trajectory: bool = True, params=None, programs=None) -> RunResult:
    """Simulate one resolved config (or the tree ``params`` of its structure, with other values:
    tuned gains) on the loop of its base kind (:func:`~ara_jax.config.free.config_loop`):
    :func:`run_prescribed` or, for the whole robot, :func:`run_free`. ``programs``: a
    :class:`~ara_jax.app._programs.ProgramCache` to take the traced programs from (the
    command's; a run of ``params`` traces as without it; the free base's keeps none)."""
    return _RUNS[config_loop(cfg).name](cfg, save_trajectory, params, programs)


def feasibility_warning(cfg: dict) -> str | None:
    """The one-line warning of the config's feasibility check on its loop (:func:`feasibility`:
    the joints' torque against ``actuator.tau_max``, checked only where it is set;
    :func:`free_feasibility`: the rotors' thrust too), or None within the limits."""
    return _FEASIBILITY[config_loop(cfg).name](cfg)


def run_prescribed(cfg: dict, save_trajectory: bool = True, params=None, programs=None):
    """:func:`run` on a prescribed base: warns (``AraNotice``) before the run when the
    reference needs more torque than ``actuator.tau_max``; metrics include
    ``reference_peak_torque``."""
    dtype = config_dtype(cfg)
    scenario = build_scenario(cfg, dtype) if params is None else build(params, dtype)
    settings = sim_settings(cfg)
    programs = programs if params is None else None  # the key is the config's, not the tree's
    peak, message = feasibility(cfg, scenario, programs)
    if message:
        warnings.warn(message, AraNotice, stacklevel=2)
    t0 = time.perf_counter()
    if programs is None:
        out: SimOutput = _SIMULATE(scenario, settings, save_trajectory)
    else:
        key = config_jsonable(cfg)
        out = programs.call("simulate", _SIMULATE, key, (settings, save_trajectory), scenario)
    out = jax.block_until_ready(out)
    wall = time.perf_counter() - t0
    traj = trajectory_dict(out.trajectory) if out.trajectory is not None else None
    metrics = metrics_dict(out.metrics)
    metrics["reference_peak_torque"] = peak
    return RunResult(metrics, traj, wall)


def config_jsonable(cfg: dict) -> dict:
    from ..io.files import to_jsonable

    return {k: to_jsonable(v) for k, v in sorted(cfg.items())}


# --------------------------------------------------------------------------- a free base
#: The unit of every entry of a free base's metrics.json: the whole robot's metrics, the arm's
#: joint metrics from the saved samples, and the two feasibility figures.
FREE_RUN_METRIC_UNITS = {
    **FREE_METRIC_UNITS,
    **{k: METRIC_UNITS[k] for k in FREE_JOINT_METRICS},
    "reference_peak_torque": "N m",
    "reference_peak_thrust": "N",
}


def _free_program(sc, settings, save_trajectory: bool):
    m, tr = free_outcome(sc, settings)
    m.pop("nonfinite")
    return m, (free_samples(tr, sc) if save_trajectory else None)


_FREE = jax.jit(_free_program, static_argnums=(1, 2))
_PEAKS = jax.jit(reference_peaks, static_argnums=(1,))


def free_feasibility(cfg: dict, scenario=None) -> tuple[dict, str | None]:
    """``({reference_peak_torque, reference_peak_thrust}, warning)`` of a free base: what
    following the reference demands with the body held still and level (the coupled inverse
    dynamics, :func:`~ara_jax.sim.free_flight.reference_peaks`), and a one-line warning naming
    ``rotors.thrust_max`` when a rotor would need more (else None). ``scenario``: the config's,
    if already built."""
    if scenario is None:
        scenario = build_free_scenario(cfg, config_dtype(cfg))
    torque, thrust = (np.asarray(x, float) for x in _PEAKS(scenario, float(cfg["sim.t_final"])))
    t_max = np.broadcast_to(np.asarray(cfg["rotors.thrust_max"], float), thrust.shape)
    message = None
    if np.any(thrust > t_max):
        worst = int(np.argmax(thrust - t_max))
        message = (
            f"rotors.thrust_max: hovering while the arm follows the reference needs up to "
            f"{thrust.max():.1f} N per rotor (rotor {worst + 1}: {thrust[worst]:.1f} N, the "
            f"coupled inverse dynamics with the body held level), above the limit "
            f"{t_max[worst]:g} N: the body will tilt or sink there"
        )
    peaks = {"reference_peak_torque": torque.tolist(), "reference_peak_thrust": thrust.tolist()}
    return peaks, message


def run_free(cfg: dict, save_trajectory: bool = True, params=None, programs=None) -> RunResult:
    """Simulate one resolved free-base config (``base.motion = "free"``): the whole robot
    (docs/free_flight.md §11). Warns (``AraNotice``) before the run when hovering while the
    arm follows the reference needs more than ``rotors.thrust_max``."""
    dtype = config_dtype(cfg)
    scenario = build_free_scenario(cfg, dtype) if params is None else build_free(params, dtype)
    settings = sim_settings(cfg)
    peaks, message = free_feasibility(cfg, scenario)
    if message:
        warnings.warn(message, AraNotice, stacklevel=2)
    t0 = time.perf_counter()
    m, samples = jax.block_until_ready(_FREE(scenario, settings, save_trajectory))
    wall = time.perf_counter() - t0
    metrics: dict[str, Any] = {}
    for k, v in m.items():
        v = np.asarray(v, float)
        if k == "diverged":
            metrics[k] = bool(v)
        elif v.ndim:
            metrics[k] = [float(x) if np.isfinite(x) else None for x in v]
        else:
            metrics[k] = float(v) if np.isfinite(v) else None
    metrics.update(peaks)
    traj = None if samples is None else {k: np.asarray(v) for k, v in samples.items()}
    return RunResult(metrics, traj, wall)


def free_samples(tr, scenario) -> dict:
    """A free base's saved samples as trajectory.csv's arrays, inside the run's program (op by
    op outside it they took 2.8 s of small compilations; inside, the run takes 1.0 s less in
    all: free_flight.toml for 1 s, 2-core AMD EPYC): today's (``q, dq, qd, dqd,
    tau, diagnostics``), the body's (``base_p`` (T, 3), ``base_quat`` (T, 4), ``base_euler``
    (T, 3) rad) and the rotors' ``thrust`` (T, k); for the figures, the robot's earth-frame
    ``arm_points`` (T, n + 1, 3) and ``rotor_points`` (T, k, 3) and ``thrust_max`` (k,)."""
    ref = jax.vmap(scenario.reference)(tr.t)
    st = tr.state
    R = jax.vmap(quat_to_rotation)(st.quat)
    arm = jax.vmap(lambda q: arm_points(scenario.robot.chain, q))(st.q)
    return {
        "t": tr.t,
        "q": st.q,
        "dq": st.dq,
        "qd": ref.qd,
        "dqd": ref.dqd,
        "tau": tr.tau,
        "diagnostics": tr.diagnostics,
        "base_p": st.p,
        "base_quat": st.quat,
        "base_euler": jax.vmap(euler_from_quat)(st.quat),
        "thrust": tr.thrust,
        "arm_points": st.p[:, None] + jnp.einsum("tij,tkj->tki", R, arm),
        "rotor_points": st.p[:, None] + jnp.einsum("tij,kj->tki", R, scenario.rotors.positions),
        "thrust_max": scenario.thrust_max,
    }


#: The run and the feasibility warning of each loop (:data:`~ara_jax.sim.loops.LOOPS`), by name.
_RUNS = {"prescribed": run_prescribed, "coupled": run_free}
_FEASIBILITY = {
    "prescribed": lambda cfg: None if cfg.get("actuator.tau_max") is None else feasibility(cfg)[1],
    "coupled": lambda cfg: free_feasibility(cfg)[1],
}
