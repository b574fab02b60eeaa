"""Closed-loop simulation: a fixed-step loop over diffrax solver steps, and adaptive reference runs.

The fixed-step loop is an outer ``lax.scan`` over save intervals with an inner ``fori_loop`` over
solver steps (``solver.step`` of a diffrax solver). Metrics accumulate inside the loop, so memory
does not grow with the number of steps; the inner loop is rematerialised (``jax.checkpoint``) so
reverse-mode gradients keep one state per save interval, but every step's residuals within an
interval (with one interval over the whole run that is every step's: 608 MiB for 16 scenarios of
3 s). :func:`simulate_batch` with ``DiscreteAdjoint()`` runs the same step through the discrete
adjoint of :mod:`ara_jax.sim.adjoint` instead: ~2 sqrt(steps) states, 1.6x faster.

One trajectory, unbatched; batch scenarios with ``jax.vmap`` (or :func:`simulate_batch`).
:class:`SimSettings` is static (hashable): changing it recompiles, changing any scenario value
does not.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
from jaxtyping import Array

from ..control.base import AbstractController
from ..model.dynamics import mcg
from .closed_loop import (
    ARM_STATES,
    QUAD_TAU,
    FlatLayout,
    LoopState,
    Quadrature,
    Scenario,
    flat_state,
    limited_command,
    loop_state,
    prepare,
    required_torque,
    scalar_field,
    vector_field,
)
from .metrics import (
    METRIC_NAMES,
    METRIC_UNITS,
    METRICS,
    RAW_INTEGRALS,
    FinishView,
    Samples,
    step_view,
)
from .settings import (
    PRECISIONS,
    SIM_CONFIG_KEYS,
    SimSettings,
    precision_dtype,
    rate_problem,
    sample_steps,
)
from .solvers import Compensated, compensated_add, two_sum_add

__all__ = [
    "SimSettings",
    "sample_steps",
    "rate_problem",
    "Metrics",
    "Trajectory",
    "SimOutput",
    "simulate",
    "simulate_trajectory",
    "simulate_diffeqsolve",
    "reference_peak_torque",
    "METRIC_NAMES",
    "METRIC_UNITS",
    "DIAGNOSTIC_NAMES",
    "PRECISIONS",
    "precision_dtype",
    "SIM_CONFIG_KEYS",
]

DIAGNOSTIC_NAMES = (
    "lyapunov",
    "M_hat_norm",
    "M_norm",
    "C_hat_norm",
    "C_norm",
    "G_hat_norm",
    "G_norm",
    "weight_norm",
)


#: Per-joint metrics, each (2,), the fields named by :data:`~.metrics.METRIC_NAMES` (see
#: docs/cli.md, "Metrics", for their definitions; the torque metrics are of the torque the plant
#: receives, after the actuator), then ``diverged`` (bool: the state left the bounds or became
#: non-finite, at
#: ``t_diverged``, s, NaN if never) and ``nonfinite`` (bool: it diverged by becoming non-finite);
#: a diverged run's metrics are NaN, never reported as if fine. Last the integrals of
#: :data:`~.metrics.RAW_INTEGRALS` (the settled e^2 and t e^2, (2,)) up to the end or, for a
#: diverged run, up to its last good state: finite and differentiable where the metrics are NaN
#: (the tuner's penalty of a diverged scenario uses them).
Metrics = NamedTuple(
    "Metrics",
    [(n, Array) for n in (*METRIC_NAMES, "diverged", "t_diverged", "nonfinite", *RAW_INTEGRALS)],
)


class Trajectory(NamedTuple):
    """Saved at ``t = 0, save_dt, ..., t_final``: q, dq, qd, dqd, tau (n, 2) (tau: the torque
    the plant receives); diagnostics (n, 8), :data:`DIAGNOSTIC_NAMES`."""

    t: Array
    q: Array
    dq: Array
    qd: Array
    dqd: Array
    tau: Array
    diagnostics: Array


class SimOutput(NamedTuple):
    metrics: Metrics
    trajectory: Trajectory | None


class Status(NamedTuple):
    """Whether and when the run diverged: ``diverged`` (bool), ``t_diverged`` (s, NaN while
    not), ``nonfinite`` (bool: by a non-finite state)."""

    diverged: Array
    t_diverged: Array
    nonfinite: Array


class LoopAcc(NamedTuple):
    """The fixed-step loop's state beside the solver's (the flat ``y`` and its compensation
    ``lo``), grouped as diffrax groups its ``State``: scalars and 2-tuples per joint.

    ``metrics``: one accumulator per entry of :data:`~.metrics.METRICS`, in order; ``status``
    (:class:`Status`); ``hold``: a sampled controller's limited command (2-tuple, N m);
    ``sensor``: the sensor's velocity estimator, the last measured angle and the filtered
    difference (two 2-tuples)."""

    metrics: tuple
    status: Status
    hold: tuple
    sensor: tuple


def _fro(A):
    return jnp.sqrt(jnp.sum(A * A))


def diagnostics(scenario: Scenario, t, y: LoopState):
    """Lyapunov part ``1/2 r^T M r + 1/2 z^T Ki z`` (Eq. 48), estimate/true norms (Fig. 10) and
    the Frobenius norm of every RBF weight (0 without a network)."""
    ctrl: AbstractController = scenario.controller
    ref = scenario.reference(t)
    e, de = ref.qd - y.q, ref.dqd - y.dq
    r = de + ctrl.sliding_gain * e
    M, C, G = mcg(scenario.plant, y.q, y.dq)
    V = 0.5 * r @ (M @ r) + 0.5 * jnp.sum(ctrl.integral_gain * ctrl.integral_state(y.ctrl) ** 2)
    Mh, Ch, Gh = ctrl.estimates(y.q, y.dq, y.ctrl)
    W = ctrl.adapted_weights(y.ctrl)
    w_norm = jnp.sqrt(sum(jnp.sum(w * w) for w in W)) if W else jnp.zeros_like(V)
    return jnp.stack([V, _fro(Mh), _fro(M), _fro(Ch), _fro(C), _fro(Gh), _fro(G), w_norm])


def _initial_state(scenario: Scenario) -> LoopState:
    dtype = jnp.result_type(scenario.q0)
    z2 = jnp.zeros(2, dtype)
    lag = scenario.actuator is not None and scenario.actuator.n_states
    return LoopState(
        q=scenario.q0,
        dq=scenario.dq0,
        ctrl=scenario.controller.init(dtype),
        quad=Quadrature(z2, z2, z2, z2, z2 if scenario.sat_tracked else None),
        act=z2 if lag else None,
    )


def _row(scenario, t, y, tau):
    ref = scenario.reference(t)
    return (y.q, y.dq, ref.qd, ref.dqd, tau, diagnostics(scenario, t, y))


def _finalize(settings: SimSettings, quad: Quadrature, metrics: tuple, status: Status) -> Metrics:
    """Metrics from the final quadratures (hi and lo parts already summed), the metrics'
    finished accumulators (each 2-tuple stacked) and the divergence status."""
    view = FinishView(quad, settings.t_final, settings.t_final - settings.settle_time)
    nan = jnp.full_like(quad.e2, jnp.nan)
    pick = lambda x: jnp.where(status.diverged, nan, x)  # noqa: E731 - a diverged run: no numbers
    values = {m.name: pick(m.finish(acc, view)) for m, acc in zip(METRICS, metrics)}
    raw = {m.raw[0]: m.raw[1](acc, view) for m, acc in zip(METRICS, metrics) if m.raw}
    return Metrics(**values, **status._asdict(), **raw)


def simulate(scenario: Scenario, settings: SimSettings, save_trajectory: bool = True) -> SimOutput:
    """Run one closed loop. Pure: jit it with ``settings`` (and ``save_trajectory``) static.

    Fixed-step solvers run ara-jax's loop on the flat scalar state (:func:`scalar_field`);
    adaptive ones go through ``diffrax.diffeqsolve`` (for reference runs with smooth sign
    functions; metrics that are not integrals then come from the saved samples).
    """
    settings.check_dtype(jnp.result_type(scenario.q0))
    if not settings.fixed_step:
        return _simulate_adaptive(scenario, settings)
    # XLA's CPU backend compiles the unbatched scalar program slowly (12 s against 2 s) and runs
    # it slowly; a batch of one avoids both. To batch, vmap simulate_trajectory instead: under
    # an outer vmap this batch of one costs about 30% (measured, docs/benchmarks.md).
    one = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], scenario)
    out = jax.vmap(lambda s: simulate_trajectory(s, settings, save_trajectory))(one)
    return jax.tree_util.tree_map(lambda x: x[0], out)


def _loop_start(scenario: Scenario, settings: SimSettings):
    """The flat initial carry ``(y0, lo0, acc0)`` and the prepared scenario of one trajectory.

    ``lo0`` is the compensation of every state (zeros) at ``precision = "compensated"``, else
    ``()``."""
    dtype = jnp.result_type(scenario.q0)
    settings.check_dtype(dtype)
    y0 = flat_state(_initial_state(scenario))
    zero = jnp.zeros((), dtype)
    z2 = (zero, zero)
    lo0 = tuple(jnp.zeros((), dtype) for _ in y0) if settings.compensated else ()
    acc0 = LoopAcc(
        metrics=tuple(m.init(zero) for m in METRICS),
        status=Status(
            diverged=jnp.asarray(False),
            t_diverged=jnp.asarray(jnp.nan, dtype),
            nonfinite=jnp.asarray(False),
        ),
        hold=z2,
        sensor=(z2, z2),
    )
    return (y0, lo0, acc0), prepare(scenario)


def batched_as(tree, ref):
    """``tree``, every leaf made a function of ``ref`` (its value unchanged: a select whose
    predicate is constant true). Under ``vmap`` a leaf of the loop's initial carry built from
    constants (zeros, flags) is unbatched, and the batching rule of ``scan`` and ``fori_loop``
    retraces the loop's body until it finds which carries the batch reaches, one pass per link
    of the chain; with the carry batched as ``ref`` from the start, one pass does.

    ``tree``: a pytree of arrays of any shapes and dtypes; ``ref``: an array of the trajectory
    (its first element is read); the result has ``tree``'s structure, shapes, dtypes and values.
    """
    r = jnp.ravel(ref)[0]
    return jax.tree_util.tree_map(
        lambda x: jax.lax.select(
            jnp.ones(jnp.shape(x), bool), x, jnp.broadcast_to(r.astype(x.dtype), jnp.shape(x))
        ),
        tree,
    )


def _finish(settings: SimSettings, scenario: Scenario, carry) -> Metrics:
    yT, loT, accT = carry
    if loT:  # the compensated state's value, rounded once
        yT = tuple(a + b for a, b in zip(yT, loT))
    metrics = tuple(tuple(jnp.stack(pair) for pair in acc) for acc in accT.metrics)
    quad = loop_state(yT, _initial_state(scenario)).quad
    return _finalize(settings, quad, metrics, accT.status)


def _sampled_control(layout: FlatLayout, dt, hold: int, comp: bool, add):
    """``control_update(n, t0, y, lo, acc, scen) -> (y, lo, acc)``: the sampled controller's
    part of step ``n`` of :func:`_make_step` (every ``hold`` steps of ``dt``; ``add`` the
    state's (compensated, where ``comp``) sum)."""
    n_ctrl = layout.n_ctrl
    where = jnp.where

    def control_update(n, t0, y, lo, acc, scen):
        """Sampled control: at a sample instant, the sensor's reading, the new limited command
        and one Euler step of the controller's state."""
        s = y[layout.ctrl]
        Tc = dt * hold
        q, dq = (y[0], y[1]), (y[2], y[3])
        sens = scen.sensor
        now = (n % hold) == 0
        if sens is not None:
            meas_prev, dq_filt = acc.sensor
            q, dq, q_prev, filt = sens.measure(n // hold, q, dq, meas_prev, dq_filt, Tc, n == 0)
            acc = acc._replace(
                sensor=(
                    tuple(where(now, a, b) for a, b in zip(q_prev, meas_prev)),
                    tuple(where(now, a, b) for a, b in zip(filt, dq_filt)),
                )
            )
        tau, ds = scen.controller.scalar_call(t0, q, dq, scen.reference.scalars(t0), s)
        tau, ds = limited_command(scen, tau, ds, acc.hold, Tc)
        s_lo = lo[layout.ctrl] if comp else (None,) * n_ctrl
        new = [add(a, a_lo, Tc * d) for a, a_lo, d in zip(s, s_lo, ds)]
        before, rest = slice(0, ARM_STATES), slice(layout.ctrl.stop, None)
        y = (*y[before], *(where(now, x, a) for (x, _), a in zip(new, s)), *y[rest])
        if comp:
            s_lo = tuple(where(now, x_lo, a) for (_, x_lo), a in zip(new, s_lo))
            lo = (*lo[before], *s_lo, *lo[rest])
        tau_hold = tuple(where(now, a, b) for a, b in zip(tau, acc.hold))
        return y, lo, acc._replace(hold=tau_hold)

    return control_update


def _divergence_check(settings: SimSettings, layout: FlatLayout, dtype):
    """``diverges(y1) -> (bad, finite)`` of :func:`_make_step`: the new flat state out of
    ``settings``' bounds or non-finite."""

    def diverges(y1):
        """``(bad, finite)`` of the new state: out of the bounds or non-finite (q, dq and the
        torque integral: a blow-up of the controller state shows in the torque)."""
        quad1 = y1[layout.quad]
        watch = (*y1[:ARM_STATES], quad1[QUAD_TAU], quad1[QUAD_TAU + 1])
        finite = jnp.all(jnp.isfinite(jnp.stack(watch)))
        out = jnp.maximum(jnp.abs(y1[0]), jnp.abs(y1[1])) > settings.q_bound
        out = out | (jnp.maximum(jnp.abs(y1[2]), jnp.abs(y1[3])) > settings.dq_bound)
        bad = ~finite | out
        # Computed once and shared: every state's select below reads the flag, and XLA had
        # copied the whole check (y1 of q and dq, |.|, the bounds) into each of them (~170
        # times a step). A square root is an op XLA does not duplicate (sqrt of 0 or 1 is
        # exact); ara_jax._materialize's division is rewritten away for this value.
        return jnp.sqrt(bad.astype(dtype)) > 0, finite

    return diverges


def _make_step(settings: SimSettings, layout: FlatLayout, dtype):
    """``step(n, carry, scenario) -> carry``: one solver step of one trajectory and the
    metrics' accumulators, on the flat carry ``(y, lo, acc)`` of :func:`_loop_start`. Pure;
    closes over static values only (so it can go through
    :func:`~ara_jax.sim.adjoint.fixed_step_loop`).

    The solver's increment ``dy`` is added to the state by compensated summation at
    ``precision = "compensated"`` (``lo`` the compensation), plainly otherwise. The torque and
    |e| over the step come from ``dy`` itself (the quadratures' increments divided by dt), never
    from the difference of two large running integrals, which in float32 loses digits.
    """
    solver = settings.solver_type(dt=settings.dt)
    term = diffrax.ODETerm(scalar_field)
    dt = jnp.asarray(settings.dt, dtype)
    hold = settings.hold_steps
    sampled = hold > 0
    settle_step = settings.settle_step
    comp = settings.compensated
    where = jnp.where
    zero = jnp.zeros((), dtype)  # not a Python 0.0: jnp.where would make it a float64 constant

    def add(x, x_lo, dx):
        """``x + dx``: compensated ``(x', lo')``, or plain ``(x + dx, x_lo)``."""
        return two_sum_add(x, x_lo, dx) if comp else (x + dx, x_lo)

    control_update = _sampled_control(layout, dt, hold, comp, add)

    def integrate(t0, t1, y, lo, args):
        """One solver step of the flat state: ``(y1, lo1, dy)``."""
        dy = solver.increment(term, t0, t1, y, args)
        if comp:
            y1, lo1 = compensated_add(y, lo, dy)
        else:
            y1, lo1 = tuple(a + b for a, b in zip(y, dy)), lo
        return y1, lo1, dy

    def metrics_step(n, t0, dy, metrics):
        """Every metric's accumulator after the step (its increments ``dy``)."""
        view = step_view(
            dy[layout.quad], dt, n == 0, n >= settle_step, t0 + 0.5 * dt, zero, add
        )  # fmt: skip
        return tuple(m.step(acc, view) for m, acc in zip(METRICS, metrics))

    diverges = _divergence_check(settings, layout, dtype)

    def one_step(n, carry, scen):
        """One solver step and the metrics' accumulators; pure in (n, carry, scen)."""
        y, lo, acc = carry
        t0 = n.astype(dtype) * dt
        t1 = t0 + dt
        if sampled:
            y, lo, acc = control_update(n, t0, y, lo, acc, scen)
            args = (scen, acc.hold)
        else:
            args = (scen, None)
        y1, lo1, dy = integrate(t0, t1, y, lo, args)
        metrics = metrics_step(n, t0, dy, acc.metrics)
        bad, finite = diverges(y1)
        st = acc.status
        newly = bad & ~st.diverged
        diverged = st.diverged | bad
        # A diverged run is frozen at its last good state, so nothing downstream turns into NaN.
        y_next = tuple(where(diverged, a, b) for a, b in zip(y, y1))
        lo_next = tuple(where(diverged, a, b) for a, b in zip(lo, lo1))
        status = Status(
            diverged=diverged,
            t_diverged=where(newly, t1, st.t_diverged),
            nonfinite=st.nonfinite | (newly & ~finite),
        )
        frozen = lambda old, new: jax.tree_util.tree_map(  # noqa: E731
            lambda a, b: where(st.diverged, a, b), old, new
        )
        acc = acc._replace(metrics=frozen(acc.metrics, metrics), status=frozen(st, status))
        return y_next, lo_next, acc

    one_step.control_update = control_update  # the rows of a saved trajectory reuse it
    return one_step


def simulate_trajectory(
    scenario: Scenario, settings: SimSettings, save_trajectory: bool = True
) -> SimOutput:
    """The closed loop of one trajectory, written to be batched with ``jax.vmap``.

    The same result as :func:`simulate`; sweeps vmap this function. Reverse-mode gradients go
    through JAX's transpose of the loop, checkpointed per save interval; for gradients of a
    batch's metrics, :func:`simulate_batch` with ``DiscreteAdjoint()`` is 1.6x faster and its
    memory grows as sqrt(steps) instead of with every step's residuals (docs/tuning.md).
    """
    settings.check_dtype(jnp.result_type(scenario.q0))
    if not settings.fixed_step:
        return _simulate_adaptive(scenario, settings)
    carry0, prepared = _loop_start(scenario, settings)
    carry0 = batched_as(carry0, scenario.q0)
    y0, _, acc0 = carry0
    template = _initial_state(scenario)
    dtype = jnp.result_type(scenario.q0)
    dt = jnp.asarray(settings.dt, dtype)
    layout = FlatLayout.of(y0, scenario)
    hold = settings.hold_steps
    sampled = hold > 0
    one_step = _make_step(settings, layout, dtype)
    full, scenario = scenario, prepared  # diagnostics at save points use the array form
    ctrl = scenario.controller
    every = settings.save_every

    @jax.checkpoint
    def segment_body(carry, k):
        n0 = k * every
        # A static trip count, so reverse mode differentiates it (as a scan).
        return jax.lax.fori_loop(0, every, lambda i, c: one_step(n0 + i, c, scenario), carry)

    def instant_tau(t, y, lo, acc, n):
        """The torque the plant receives at ``t = n dt`` (after the actuator)."""
        if sampled:
            u = one_step.control_update(n, t, y, lo, acc, scenario)[2].hold
        else:
            s = y[layout.ctrl]
            ref = scenario.reference.scalars(t)
            tau, ds = ctrl.scalar_call(t, (y[0], y[1]), (y[2], y[3]), ref, s)
            u, _ = limited_command(scenario, tau, ds)
        if layout.n_act:
            u = y[layout.act]
        return jnp.stack(u)

    def row(t, y, lo, acc, n):
        return _row(full, t, loop_state(y, template), instant_tau(t, y, lo, acc, n))

    def segment(carry, k):
        carry = segment_body(carry, k)
        if not save_trajectory:
            return carry, None
        y, lo, acc = carry
        n = (k + 1) * every
        return carry, row(n * dt, y, lo, acc, n)

    ks = jnp.arange(settings.n_save)
    carryT, rows = jax.lax.scan(segment, carry0, ks)
    metrics = _finish(settings, full, carryT)
    if not save_trajectory:
        return SimOutput(metrics, None)
    row0 = row(jnp.zeros((), dtype), y0, carry0[1], acc0, 0)
    cat = [jnp.concatenate([r0[None], r], axis=0) for r0, r in zip(row0, rows)]
    t = jnp.linspace(0.0, settings.t_final, settings.n_save + 1, dtype=dtype)
    return SimOutput(metrics, Trajectory(t, *cat))


def reference_peak_torque(scenario: Scenario, settings: SimSettings, step: float = 1e-3):
    """The peak over ``[0, t_final]`` of |:func:`~.closed_loop.required_torque`| per joint (2,),
    N m: what following the reference demands of the actuator. Sampled every ``step`` s (or
    ``save_dt``, if finer). One trajectory; vmap it for a batch."""
    h = min(step, settings.save_dt)
    n = max(1, int(math.ceil(settings.t_final / h)))
    ts = jnp.linspace(0.0, settings.t_final, n + 1, dtype=jnp.result_type(scenario.q0))
    tau = jax.vmap(lambda t: required_torque(scenario, t))(ts)
    return jnp.max(jnp.abs(tau), axis=0)


def _simulate_adaptive(scenario: Scenario, settings: SimSettings) -> SimOutput:
    dtype = jnp.result_type(scenario.q0)
    y0 = _initial_state(scenario)
    ts = jnp.linspace(0.0, settings.t_final, settings.n_save + 1, dtype=dtype)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        settings.solver_type(),
        jnp.asarray(0.0, dtype),
        jnp.asarray(settings.t_final, dtype),
        jnp.asarray(settings.dt, dtype),
        y0,
        args=(scenario, None),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=settings.rtol, atol=settings.atol),
        max_steps=settings.max_steps,
        throw=False,
    )
    ys = sol.ys

    def at(i):
        return jax.tree_util.tree_map(lambda a: a[i], ys)

    def row(t, y):
        tau, _ = scenario.controller(t, y.q, y.dq, scenario.reference(t), y.ctrl)
        return _row(scenario, t, y, tau)

    rows = jax.vmap(row)(ts, ys)
    traj = Trajectory(ts, *rows)
    yT = at(-1)
    settled = ts >= settings.settle_time - 1e-12
    finite = jnp.all(jnp.isfinite(traj.q)) & (sol.result == diffrax.RESULTS.successful)
    S = Samples(
        t=ts,
        e=jnp.abs(traj.qd - traj.q),
        tau=traj.tau,
        settled=settled,
        quad=ys.quad,
        i_settle=jnp.argmax(settled),
    )
    status = Status(
        diverged=~finite,
        t_diverged=jnp.where(finite, jnp.nan, ts[-1]),
        nonfinite=~jnp.all(jnp.isfinite(traj.q)),
    )
    metrics = tuple(m.samples(S) for m in METRICS)
    return SimOutput(_finalize(settings, yT.quad, metrics, status), traj)


def simulate_diffeqsolve(scenario: Scenario, settings: SimSettings):
    """The same fixed-step closed loop through plain ``diffrax.diffeqsolve`` (continuous control).

    Returns the saved states at the save times. Used to check ara-jax's loop against diffrax and
    as the benchmark's "plain diffrax" path.
    """
    solver = settings.solver_type(dt=settings.dt)
    if settings.compensated:
        solver = Compensated(solver)
    dtype = jnp.result_type(scenario.q0)
    settings.check_dtype(dtype)
    ts = jnp.linspace(0.0, settings.t_final, settings.n_save + 1, dtype=dtype)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        solver,
        jnp.asarray(0.0, dtype),
        jnp.asarray(settings.t_final, dtype),
        jnp.asarray(settings.dt, dtype),
        _initial_state(scenario),
        args=(scenario, None),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.ConstantStepSize(),
        max_steps=settings.n_steps + 1,
    )
    return sol.ys
