"""The whole robot's metrics (docs/free_flight.md §11), from a run's saved samples: the body's and
the end effector's errors, the tilt, the rotors' use, the arm's joints, each one entry of
:data:`~.metrics.FLIGHT_METRICS`, and whether the run diverged.

:func:`flight_samples` makes what the entries read (:class:`~.metrics.FlightSamples`) from a
trajectory (:class:`~.free_flight.FreeTrajectory`: ``t`` (T,), ``state`` a
:class:`~ara_jax.model.floating.FreeState` of (T, ...) arrays, ``tau`` (T, n), ``thrust`` and
``thrust_cmd`` (T, k)) and its scenario (:class:`~.free_flight.FreeFlightScenario`); a metric
added to that tuple is reported by ``simulate``, the sweeps and the held-out tables with no other
change. One trajectory per call; batch with ``jax.vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model.floating import tip_position
from ..model.kinematics import rot_z
from ..model.rotation import quat_to_rotation
from .metrics import FLIGHT_METRICS, FlightSamples, distance

__all__ = [
    "FREE_METRIC_UNITS",
    "FREE_JOINT_METRICS",
    "FREE_SWEEP_METRICS",
    "set_point",
    "ee_error",
    "flight_samples",
    "free_metrics",
    "joint_metrics",
]

#: The whole robot's own metrics (a number each) and the divergence status, with their units
#: (metrics.json, results.csv, the tuner).
FREE_METRIC_UNITS = {
    **{m.name: m.unit for m in FLIGHT_METRICS if not m.per_joint},
    "diverged": "1",
    "t_diverged": "s",
}
#: The arm's joint metrics a free base reports, as the prescribed loop names them
#: (:data:`~.metrics.METRIC_UNITS`), each (n,), computed from the saved samples.
FREE_JOINT_METRICS = tuple(m.name for m in FLIGHT_METRICS if m.per_joint)
#: A free base's metrics per scenario in a sweep's results.csv and the tuner, in order: the whole
#: robot's (one column each) and the arm's joint metrics (a column per joint).
FREE_SWEEP_METRICS = tuple(m.name for m in FLIGHT_METRICS)


def set_point(sc):
    """The body's set point ``(position (3,) m, yaw rad)`` of a scenario: the flight
    controller's, or for an open-loop flight the initial position and yaw."""
    fl_ = sc.flight
    if hasattr(fl_, "position"):
        return fl_.position, fl_.yaw
    R = quat_to_rotation(sc.x0.quat)
    return sc.x0.p, jnp.arctan2(R[1, 0], R[0, 0])


def _reference_q(tr, sc):
    """The reference joint angles (T, n), rad, at the saved samples' times."""
    return jax.vmap(lambda t: sc.reference(t).qd)(tr.t)


def ee_error(tr, sc, R=None, qd=None):
    """The end effector's distance (T,), m, at each saved sample from where the reference
    joint angles would put it with the body level at its set point, yawed to the set yaw
    (earth frame); its derivative 0 where the distance is 0 (:func:`~.metrics.distance`). ``R``:
    the samples' body rotations (T, 3, 3), ``qd`` the reference angles there (T, n), if
    computed already."""
    p_set, yaw = set_point(sc)
    chain = sc.robot.chain
    if R is None:
        R = jax.vmap(quat_to_rotation)(tr.state.quat)
    ee = tr.state.p + jnp.einsum(
        "tij,tj->ti", R, jax.vmap(lambda q: tip_position(chain, q))(tr.state.q)
    )
    qd = _reference_q(tr, sc) if qd is None else qd
    Ry = rot_z(yaw)
    ee_ref = p_set + jax.vmap(lambda q: Ry @ tip_position(chain, q))(qd)
    return distance(ee - ee_ref)


def flight_samples(tr, sc, settle_time: float = 0.0, R=None) -> FlightSamples:
    """What the whole robot's metrics read of a trajectory's saved samples
    (:class:`~.metrics.FlightSamples`); ``settle_time`` (s) starts the settled span, ``R`` the
    samples' body rotations (T, 3, 3) if computed already."""
    p_set, _ = set_point(sc)
    if R is None:
        R = jax.vmap(quat_to_rotation)(tr.state.quat)
    qd = _reference_q(tr, sc)
    return FlightSamples(
        t=tr.t,
        e_base=distance(tr.state.p - p_set),
        tilt=jnp.arccos(jnp.clip(R[:, 2, 2], -1.0, 1.0)),
        e_ee=ee_error(tr, sc, R, qd),
        settled=tr.t >= settle_time - 1e-9,
        saturated=(tr.thrust_cmd < 0.0) | (tr.thrust_cmd > sc.thrust_max),
        thrust=tr.thrust,
        e_joint=jnp.abs(qd - tr.state.q),
        tau=tr.tau,
    )


def free_metrics(tr, sc, settle_time: float = 0.0, tilt_bound: float = 1.0,
                 position_bound: float = 10.0, samples: FlightSamples | None = None):  # fmt: skip
    """The run's metrics (:data:`FREE_METRIC_UNITS`: each entry of
    :data:`~.metrics.FLIGHT_METRICS` that is not per joint, then the status) over its saved
    samples, as scalars.

    ``diverged``: a non-finite state, a tilt past ``tilt_bound`` (rad) or the body past
    ``position_bound`` (m) from the set point at any sample; ``t_diverged`` the first such
    sample's time (s, NaN if none); ``nonfinite`` whether the state became non-finite (not in
    :data:`FREE_METRIC_UNITS`: a sweep's status). ``samples``: the run's
    :func:`flight_samples` at ``settle_time``, if made already.
    """
    S = flight_samples(tr, sc, settle_time) if samples is None else samples
    out = {m.name: m.value(S) for m in FLIGHT_METRICS if not m.per_joint}
    finite_t = jnp.all(jnp.isfinite(tr.state.p), axis=-1) & jnp.all(
        jnp.isfinite(tr.state.quat), axis=-1
    )
    # (a NaN tilt or distance compares False: the finite test catches those samples)
    bad = (~finite_t) | (S.tilt > tilt_bound) | (S.e_base > position_bound)
    diverged = jnp.any(bad)
    out["diverged"] = diverged.astype(tr.thrust.dtype)
    out["t_diverged"] = jnp.where(diverged, tr.t[jnp.argmax(bad)], jnp.nan)
    out["nonfinite"] = ~jnp.all(finite_t)
    return out


def joint_metrics(tr, sc, settle_time: float = 0.0, samples: FlightSamples | None = None):
    """The arm's :data:`FREE_JOINT_METRICS` of a run, each (n,), from its saved samples (the
    prescribed loop integrates them per step; these read every ``save_every`` steps): the
    joint error ``e = q_d - q`` (rad) and the torque ``tau`` (N m). ``rms_error_settled`` is
    the root mean square over the samples at ``t >= settle_time``. ``samples`` as for
    :func:`free_metrics`."""
    S = flight_samples(tr, sc, settle_time) if samples is None else samples
    return {m.name: m.value(S) for m in FLIGHT_METRICS if m.per_joint}
