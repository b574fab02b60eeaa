"""A run's metrics, each declared once: what it accumulates over a step, how it is finished.

The arm's (:data:`METRICS`) are integrated along the prescribed loop's steps; the whole robot's
(:data:`FLIGHT_METRICS`, :class:`SampledMetric`) are read off its saved samples
(:class:`FlightSamples`, made by :func:`~.free_metrics.flight_samples`).

Every metric is per joint, a (2,) array once finished; a diverged run reports it as NaN. A
:class:`Metric` declares its name and unit, its accumulator (``init``: a tuple of per-joint
2-tuples, or none for a metric read off the loop's running integrals), what one solver step adds
(``step``, from the step's :class:`StepView`), how the final value follows (``finish``) and, for
the adaptive solvers that save samples instead of stepping through ara-jax's loop, the same
accumulator from the saved samples (``samples``). Both loop paths use these declarations, so a new
metric is one entry of :data:`METRICS`.

The running integrals (:class:`~.closed_loop.Quadrature`: e^2, |e|, tau, tau^2 and the saturated
fraction) are integrated by the solver with the state; a step sees their increments (``dquad``),
never the difference of two large running values, which in float32 loses digits. An accumulated
sum is compensated (two-sum, ``view.add``) at ``precision = "compensated"``: such a metric keeps
``(sum, lo)`` pairs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp
from jaxtyping import Array

from .closed_loop import QUAD_AE, QUAD_E2, QUAD_TAU, Quadrature

__all__ = [
    "Metric",
    "StepView",
    "FinishView",
    "Samples",
    "METRICS",
    "METRIC_NAMES",
    "METRIC_UNITS",
    "RAW_INTEGRALS",
    "FlightSamples",
    "SampledMetric",
    "FLIGHT_METRICS",
    "distance",
]


class StepView(NamedTuple):
    """What a metric sees of one solver step ``[t0, t0 + dt]`` (2-tuples per joint):
    ``tau_mean`` the mean torque the plant received, ``e_step`` the mean |e|, ``e2`` the
    integral of e^2 over the step; ``first`` (the first step), ``settled`` (at or after
    ``sim.settle_time``), ``t_mid`` the step's midpoint (s), ``zero`` a 0 of the run's dtype and
    ``add(x, lo, dx)`` the (compensated) sum ``(x', lo')``."""

    tau_mean: tuple
    e_step: tuple
    e2: tuple
    first: Array
    settled: Array
    t_mid: Array
    zero: Array
    add: Callable


class FinishView(NamedTuple):
    """What finishing sees: the final running integrals (:class:`Quadrature`, (2,) each), the
    horizon ``T`` and the settled span ``Ts`` (s)."""

    quad: Quadrature
    T: float
    Ts: float


class Samples(NamedTuple):
    """An adaptive solver's saved run: ``t`` (n,), ``e`` |q_d - q| (n, 2), ``tau`` (n, 2),
    ``settled`` (n,) bool, ``quad`` the running integrals at each sample (fields (n, 2)),
    ``i_settle`` the first settled sample."""

    t: Array
    e: Array
    tau: Array
    settled: Array
    quad: Quadrature
    i_settle: Array


@dataclasses.dataclass(frozen=True)
class Metric:
    """One metric: ``name``, ``unit`` (per joint), ``doc``; ``init(zero)`` its accumulator (a
    tuple of 2-tuples; ``()`` for none), ``step(acc, view)`` the accumulator after a step,
    ``finish(acc, view)`` the (2,) value from the finished accumulator (each 2-tuple stacked,
    each compensated pair summed), ``samples(S)`` the finished accumulator of an adaptive run.
    ``raw``: ``(name, fn)``, a finite copy of the integral behind the value (``fn(acc, view)``),
    kept beside the metrics under ``name`` even where the run diverged and the metric is NaN
    (the tuner's penalty of a diverged scenario reads it), or None."""

    name: str
    unit: str
    doc: str
    finish: Callable[[tuple, FinishView], Array]
    init: Callable[[Any], tuple] = lambda zero: ()
    step: Callable[[tuple, StepView], tuple] = lambda acc, v: acc
    samples: Callable[[Samples], tuple] = lambda S: ()
    raw: tuple[str, Callable[[tuple, FinishView], Array]] | None = None


def _pair(f):
    """Per joint: ``(f(0), f(1))``."""
    return tuple(f(k) for k in range(2))


def _sum_step(term):
    """A compensated running sum of ``term(view, k)``: its accumulator is ``((x1, x2), (lo1,
    lo2))``."""

    def step(acc, v):
        (x, lo) = acc
        new = _pair(lambda k: v.add(x[k], lo[k], term(v, k)))
        return (tuple(a for a, _ in new), tuple(b for _, b in new))

    return step


def _sum_init(zero):
    return ((zero, zero), (zero, zero))


def _summed(acc):
    """A finished compensated sum (``(x, lo)`` stacked): its value."""
    x, lo = acc
    return x + lo


def _trapezoid(y, t):
    return jnp.sum(0.5 * (y[1:] + y[:-1]) * jnp.diff(t)[:, None], axis=0)


def _max_step(value, when=None):
    """A running maximum of ``value(view, k)`` (only while ``when(view)``, if given)."""

    def step(acc, v):
        (m,) = acc
        new = _pair(lambda k: jnp.maximum(m[k], value(v, k)))
        if when is not None:
            new = _pair(lambda k: jnp.where(when(v), new[k], m[k]))
        return (new,)

    return step


def _e2_settled(acc, f):
    """The settled integral of e^2, never below 0 (a compensated sum can round under it)."""
    return jnp.maximum(_summed(acc), 0.0)


_zero_lo = lambda S: jnp.zeros_like(S.tau[-1])  # noqa: E731 - an adaptive sum's (absent) lo

#: The metrics, in the order of results.csv's columns and metrics.json: the one list of them.


def _sqrt(x):
    """``sqrt(x)`` of a mean of squares, its derivative 0 rather than NaN where ``x`` is 0 (a
    run with no torque, a joint with no error: the tuner's loss squares the RMS, and
    ``d sqrt(x) ** 2`` at 0 is ``0 * inf``); the value is sqrt's, NaN stays NaN."""
    pos, one = x > 0, jnp.ones_like(x)  # constants in x's dtype: a float32 run stays float32
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, one)), x * (one - one))


METRICS: tuple[Metric, ...] = (
    Metric(
        "rms_error", "rad", "sqrt of the mean of e^2 over the run",
        finish=lambda acc, f: _sqrt(f.quad.e2 / f.T),
    ),
    Metric(
        "rms_error_settled", "rad", "the same from sim.settle_time on",
        init=_sum_init,
        step=_sum_step(lambda v, k: jnp.where(v.settled, v.e2[k], v.zero)),
        finish=lambda acc, f: _sqrt(_e2_settled(acc, f) / f.Ts),
        samples=lambda S: (S.quad.e2[-1] - S.quad.e2[S.i_settle], _zero_lo(S)),
        raw=("e2_settled_integral", lambda acc, f: _e2_settled(acc, f)),
    ),
    Metric(
        "max_abs_error_settled", "rad", "max |e| from sim.settle_time on (per step)",
        init=lambda zero: ((zero, zero),),
        step=_max_step(lambda v, k: v.e_step[k], when=lambda v: v.settled),
        finish=lambda acc, f: acc[0],
        samples=lambda S: (jnp.max(jnp.where(S.settled[:, None], S.e, 0.0), axis=0),),
    ),
    Metric(
        "iae", "rad s", "the integral of |e| over the run",
        finish=lambda acc, f: f.quad.ae,
    ),
    Metric(
        "max_abs_torque", "N m", "max |tau| the plant received (per step)",
        init=lambda zero: ((zero, zero),),
        step=_max_step(lambda v, k: jnp.abs(v.tau_mean[k])),
        finish=lambda acc, f: acc[0],
        samples=lambda S: (jnp.max(jnp.abs(S.tau), axis=0),),
    ),
    Metric(
        "rms_torque", "N m", "sqrt of the mean of tau^2",
        finish=lambda acc, f: _sqrt(f.quad.tau2 / f.T),
    ),
    Metric(
        "torque_variation", "N m/s", "the total variation of tau per second",
        init=lambda zero: ((zero, zero), *_sum_init(zero)),
        step=lambda acc, v: (
            v.tau_mean,
            *_sum_step(
                lambda v, k: jnp.where(v.first, v.zero, jnp.abs(v.tau_mean[k] - acc[0][k]))
            )(acc[1:], v),
        ),
        finish=lambda acc, f: _summed(acc[1:]) / f.T,
        samples=lambda S: (
            S.tau[-1], jnp.sum(jnp.abs(jnp.diff(S.tau, axis=0)), axis=0), _zero_lo(S)
        ),
    ),
    Metric(
        "saturation_fraction", "1", "the fraction of the run the command sits at tau_max",
        finish=lambda acc, f: (
            jnp.zeros_like(f.quad.e2) if f.quad.sat is None else f.quad.sat / f.T
        ),
    ),
    Metric(
        "itse", "rad^2 s^2", "the integral of t e^2 over the run",
        init=_sum_init,
        step=_sum_step(lambda v, k: v.t_mid * v.e2[k]),
        finish=lambda acc, f: _summed(acc),
        samples=lambda S: (_trapezoid(S.t[:, None] * S.e**2, S.t), _zero_lo(S)),
        raw=("te2_integral", lambda acc, f: _summed(acc)),
    ),
    Metric(
        "max_abs_error", "rad", "max |e| over the whole run, start-up included (per step)",
        init=lambda zero: ((zero, zero),),
        step=_max_step(lambda v, k: v.e_step[k]),
        finish=lambda acc, f: acc[0],
        samples=lambda S: (jnp.max(S.e, axis=0),),
    ),
)  # fmt: skip

METRIC_NAMES = tuple(m.name for m in METRICS)
#: The unit of each metric (per joint), as metrics.json, results.csv and the CLI report it.
METRIC_UNITS = {**{m.name: m.unit for m in METRICS}, "t_diverged": "s"}
#: The finite, unpicked integrals kept beside the metrics (``Metric.raw``).
RAW_INTEGRALS = tuple(m.raw[0] for m in METRICS if m.raw is not None)


def step_view(dquad, dt, first, settled, t_mid, zero, add) -> StepView:
    """The :class:`StepView` of a step from the quadratures' increments ``dquad`` (flat)."""
    return StepView(
        tau_mean=_pair(lambda k: dquad[QUAD_TAU + k] / dt),
        # |e| over the step from its integral (the solver's quadrature of |e|): no extra
        # evaluation of the reference per step; within O(dt) of the pointwise maximum.
        e_step=_pair(lambda k: dquad[QUAD_AE + k] / dt),
        e2=_pair(lambda k: dquad[QUAD_E2 + k]),
        first=first,
        settled=settled,
        t_mid=t_mid,
        zero=zero,
        add=add,
    )


# --------------------------------------------------------------------------- the whole robot's
class FlightSamples(NamedTuple):
    """What a metric of the whole robot sees of a run's saved samples (T samples, k rotors, n
    joints): ``t`` (T,) s; ``e_base`` (T,) m the body origin's distance from the set point;
    ``tilt`` (T,) rad the angle between body z and earth z; ``e_ee`` (T,) m the end effector's
    distance from where the reference puts it (the body level at its set point, yawed to the set
    yaw); ``settled`` (T,) bool at or after ``settle_time``; ``saturated`` (T, k) bool a rotor's
    command outside ``[0, thrust_max]``; ``thrust`` (T, k) N; ``e_joint`` (T, n) rad the joints'
    ``|q_d - q|``; ``tau`` (T, n) N m."""

    t: Array
    e_base: Array
    tilt: Array
    e_ee: Array
    settled: Array
    saturated: Array
    thrust: Array
    e_joint: Array
    tau: Array


@dataclasses.dataclass(frozen=True)
class SampledMetric:
    """One metric of the whole robot, read off its saved samples: ``name``, ``unit``, ``doc``,
    ``value(S)`` from a :class:`FlightSamples` (a scalar, or (n,) where ``per_joint``: the arm's
    metrics, named as the prescribed loop's :data:`METRICS` name theirs)."""

    name: str
    unit: str
    doc: str
    value: Callable[[FlightSamples], Array]
    per_joint: bool = False


def _settled_rms(x, settled):
    """The root mean square of ``x`` (T,) or (T, n) over the settled samples (at least one);
    its derivative 0 where every such sample is 0 (:func:`_sqrt`)."""
    count = jnp.maximum(jnp.sum(settled), 1)
    if x.ndim == 2:
        return _sqrt(jnp.sum(jnp.where(settled[:, None], x**2, 0.0), axis=0) / count)
    return _sqrt(jnp.sum(jnp.where(settled, x**2, 0.0)) / count)


def distance(v):
    """``|v|`` over the last axis (a Euclidean distance, m), its derivative 0 rather than NaN
    where ``v`` is 0 (the body starts at its set point: ``d |v|`` there is ``0 / 0``, and a
    loss that squares the distance would carry the NaN); the value is ``jnp.linalg.norm``'s,
    NaN stays NaN."""
    return _sqrt(jnp.sum(v * v, axis=-1))


#: The whole robot's metrics, in the order of metrics.json and results.csv's columns: the body's
#: and the end effector's (a number each), then the arm's (a column per joint).
FLIGHT_METRICS: tuple[SampledMetric, ...] = (
    SampledMetric(
        "base_position_error_rms", "m", "the body origin's RMS distance from the set point",
        lambda S: _sqrt(jnp.mean(S.e_base**2)),
    ),
    SampledMetric(
        "base_position_error_max", "m", "the body origin's largest distance from the set point",
        lambda S: jnp.max(S.e_base),
    ),
    SampledMetric(
        "tilt_max", "rad", "the largest angle between body z and earth z",
        lambda S: jnp.max(S.tilt),
    ),
    SampledMetric(
        "ee_error_rms_settled", "m", "the end effector's RMS error from sim.settle_time on",
        lambda S: _settled_rms(S.e_ee, S.settled),
    ),
    SampledMetric(
        "ee_error_max", "m", "the end effector's largest error, start-up included",
        lambda S: jnp.max(S.e_ee),
    ),
    SampledMetric(
        "rotor_saturation_fraction", "1",
        "the share of (sample, rotor) pairs whose command lay outside [0, thrust_max]",
        lambda S: jnp.mean(S.saturated.astype(S.thrust.dtype)),
    ),
    SampledMetric(
        "thrust_min", "N", "the smallest thrust any rotor gave", lambda S: jnp.min(S.thrust)
    ),
    SampledMetric(
        "thrust_max_used", "N", "the largest thrust any rotor gave", lambda S: jnp.max(S.thrust)
    ),
    SampledMetric(
        "rms_error_settled", "rad", "the joints' RMS error from sim.settle_time on (samples)",
        lambda S: _settled_rms(S.e_joint, S.settled), per_joint=True,
    ),
    SampledMetric(
        "max_abs_error_settled", "rad", "max |e| from sim.settle_time on (samples)",
        lambda S: jnp.max(jnp.where(S.settled[:, None], S.e_joint, 0.0), axis=0),
        per_joint=True,
    ),
    SampledMetric(
        "max_abs_error", "rad", "max |e| over the whole run (samples)",
        lambda S: jnp.max(S.e_joint, axis=0), per_joint=True,
    ),
    SampledMetric(
        "max_abs_torque", "N m", "max |tau| the arm received (samples)",
        lambda S: jnp.max(jnp.abs(S.tau), axis=0), per_joint=True,
    ),
)  # fmt: skip
