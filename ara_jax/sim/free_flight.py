"""The closed loop of the whole aerial robot (docs/free_flight.md §7): the free-flying body and
the arm as one system (:mod:`ara_jax.model.floating`), rotors with a thrust limit and an
optional first-order lag, wind on the body, a flight controller (:mod:`ara_jax.control.flight`)
and any of the arm's controllers, stepped by the manifold Runge-Kutta step.

The arm's controller sees the joints (as on a fixed base) and the flight controller the body's
true state; both run continuously (evaluated at every Runge-Kutta stage). One trajectory per
call; batch with ``jax.vmap``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..control.base import AbstractController, flatten_scalars, unflatten_scalars
from ..control.flight import Allocation
from ..control.reference import SineReference
from ..model import floating_scalar as fs
from ..model import scalars as sm
from ..model.disturbance import Disturbance
from ..model.floating import (
    Chain,
    FreeBody,
    FreeFlyer,
    FreeState,
    Rotors,
    inverse_dynamics,
)
from ..model.plants import PhysicalArm
from ..model.trig import sincos_vectorised
from .free_metrics import flight_samples, free_metrics, joint_metrics
from .free_tables import PayloadStep, RotorParams, Wind
from .hardware import Actuator, Sensor
from .simulate import batched_as, diagnostics
from .solvers import MANIFOLD, ManifoldRK, manifold_of

__all__ = [
    "Wind",
    "RotorParams",
    "PayloadStep",
    "FreeFlightScenario",
    "FreeTrajectory",
    "free_flyer",
    "arm_chain",
    "free_field",
    "simulate_free",
    "hover_wrench",
    "hover_thrust",
    "reference_thrust",
    "reference_peaks",
    "free_outcome",
]


def arm_chain(arm: PhysicalArm) -> Chain:
    """The links of a physical two-link arm as a :class:`~ara_jax.model.floating.Chain` (its
    mount and payload): what a free-flying robot carries, and what the MJCF writer writes."""
    return Chain(
        m=arm.m,
        l=arm.l,
        lc=arm.lc,
        inertia=arm.inertia,
        payload_mass=arm.payload_mass,
        payload_inertia=arm.payload_inertia,
        mount=arm.mount,
    )


def free_flyer(arm: PhysicalArm, body: FreeBody) -> FreeFlyer:
    """The whole robot of a physical two-link arm (its mount, payload and gravity) on ``body``."""
    return FreeFlyer(body=body, chain=arm_chain(arm), g=arm.g)


class FreeFlightScenario(eqx.Module):
    """One run of the whole robot. ``thrust_max`` (k,) N; ``time_constant`` (s) of each
    rotor's thrust lag, or None for none; ``flight`` a flight controller (given the joint
    torque that reaches the links: the arm's command less the joints' friction, as a joint
    torque sensor would read it), ``arm`` an arm controller following ``reference``;
    ``disturbance`` the joints' friction (its wrench is not applied here); ``x0`` the initial
    state."""

    robot: FreeFlyer
    rotors: Rotors
    thrust_max: Float[Array, " k"]
    wind: Wind
    flight: eqx.Module
    arm: AbstractController
    reference: SineReference
    disturbance: Disturbance
    x0: FreeState
    time_constant: Float[Array, ""] | None = None
    #: The joints' torque limit (:class:`~.hardware.Actuator`, its ``tau_max``), or None.
    actuator: Actuator | None = None
    #: The arm as its fixed-base model (:class:`PhysicalArm`), for the saved diagnostics (the
    #: Lyapunov part and the estimate/true norms of the prescribed loop's trajectory.csv).
    plant: PhysicalArm | None = None
    #: Whether ``disturbance.wrench`` acts at the end effector (False: it is zero, and the step
    #: skips it).
    tip_wrench: bool = eqx.field(static=True, default=False)
    #: What the arm's sampled controller reads (:class:`~.hardware.Sensor`), or None: the true
    #: joint angles and rates.
    sensor: Sensor | None = None
    #: The payload changing in flight (:class:`~.free_tables.PayloadStep`), or None. With a
    #: step the flight controller keeps its own model (``shared_model`` False): the robot before.
    payload_step: PayloadStep | None = None

    @property
    def shared_model(self) -> bool:
        """Whether the flight controller's model is ``robot`` itself (it sees the true robot),
        so that the dynamics' terms at a stage are computed once for both: unless the payload
        steps (then the controller keeps its model of the robot before the step)."""
        return self.payload_step is None or not self.payload_step.given


class Aux(NamedTuple):
    """What moves with the robot: the arm controller's state, the rotors' lagged thrusts, the
    joints' lagged torques (the arm's motor lag, ``actuator.time_constant``; () without) and the
    flight controller's state (a flat tuple of arrays of shape (); () for a stateless one:
    :class:`~ara_jax.control.flight.AbstractFlight`)."""

    ctrl: object
    thrust: Array | tuple
    arm: Array | tuple = ()
    flight: tuple = ()


class FreeTrajectory(NamedTuple):
    """Saved samples, each with a leading time axis: ``t`` (T,) s, ``state`` (FreeState of
    (T, ...)), ``thrust`` (T, k) the rotors' thrusts (N, after limit and lag), ``thrust_cmd``
    (T, k) the flight controller's command, ``tau`` (T, n) the arm's torque (N m);
    ``diagnostics`` (T, 8) the prescribed loop's (:data:`~.simulate.DIAGNOSTIC_NAMES`, the
    true terms those of the arm on a level body) where the scenario has its ``plant``, else
    None."""

    t: Array
    state: FreeState
    thrust: Array
    thrust_cmd: Array
    tau: Array
    diagnostics: Array | None = None


class Inputs(NamedTuple):
    """What drives the whole robot at one instant (:func:`_inputs`, :func:`_scalar_inputs`):
    the arm's torque at the joints (after the limit and the motor lag), the net joint torque
    (less the friction), the arm controller's state rate, the flight command, the rotors'
    thrusts, and the rates ``(dthrust, darm, dflight)`` of the rotors' lag, the arm's lag and
    the flight controller's state (each () where there is none)."""

    tau: Any
    net: Any
    dctrl: Any
    cmd: Any
    thrust: Any
    rates: tuple


def _inputs(sc: FreeFlightScenario, t, x: FreeState, aux: Aux, held=None, arm_held=None):
    """The arm's torque (what reaches the joints: after the limit and the motor lag), the net
    joint torque, the arm controller's state rate, the flight command (``held``, a sampled
    flight controller's last, if given), the rotors' thrusts and the rates of both lags (the
    rotors', the arm's: each () without), as arrays. ``arm_held``: a sampled arm controller's
    limited command (2,), N m, held since its last sample (its state frozen in between); None:
    the arm's controller runs continuously. The array view of :func:`_scalar_inputs`."""
    sf, xs, z = fs.unpack(sc.robot), fs.unpack_state(x), _aux_scalars(aux)
    at = fs.terms(sf, xs) if sc.shared_model else None
    held = None if held is None else sm.unpack_vector(held)
    arm_held = None if arm_held is None else sm.unpack_vector(arm_held)
    tau, net, dctrl, cmd, thrust, (dthrust, darm, dflight) = _scalar_inputs(
        sc, sf, t, xs, z, at, held, arm_held
    )
    like = x.v[0]
    vec = lambda v: jnp.stack([sm.to_value(e, like) for e in v]) if len(v) else ()  # noqa: E731
    dctrl = unflatten_scalars(tuple(sm.to_value(e, like) for e in dctrl), aux.ctrl)
    dflight = tuple(sm.to_value(e, like) for e in dflight)
    return Inputs(
        vec(tau), vec(net), dctrl, vec(cmd), vec(thrust), (vec(dthrust), vec(darm), dflight)
    )


def _limited(sc: FreeFlightScenario, tau, dctrl, prev=None, Tc=None):
    """The arm's limited command (2,) and its controller's flat state rate after the
    anti-windup, from its torque ``tau`` (2,) and state rate ``dctrl``; ``prev`` the last
    sample's limited command and ``Tc`` the sample period (for the slew limit). Without an
    actuator, the command as it is. The array view of :func:`_limited_scalars`."""
    prev = None if prev is None else (prev[0], prev[1])
    u, ds = _limited_scalars(sc, (tau[0], tau[1]), flatten_scalars(dctrl), prev, Tc)
    return jnp.stack(u), ds


def free_field(sc: FreeFlightScenario, t, x: FreeState, aux: Aux, held=None, arm_held=None):
    """The vector field: ``((dv, dw, ddq), daux)`` at time ``t`` (s), as arrays; ``held`` (k,)
    the flight command a sampled flight controller holds, ``arm_held`` (2,) the torque command
    a sampled arm controller holds (None: that controller runs continuously). The array view
    of :func:`free_field_scalar`, which the loop steps."""
    held = None if held is None else sm.unpack_vector(held)
    arm_held = None if arm_held is None else sm.unpack_vector(arm_held)
    (dv, dw, ddq), dz = free_field_scalar(
        sc, fs.unpack(sc.robot), t, fs.unpack_state(x), _aux_scalars(aux), held, arm_held
    )
    like = x.v[0]
    vec = lambda v: jnp.stack([sm.to_value(e, like) for e in v])  # noqa: E731
    dz = dz._replace(ctrl=tuple(sm.to_value(e, like) for e in dz.ctrl))
    return (vec(dv), vec(dw), vec(ddq)), _aux_arrays(dz, aux)


# --------------------------------------------------------------------------- the step on scalars
# The loop steps the robot on scalars (ara_jax.model.floating_scalar): under vmap each scalar
# of one trajectory is one (B,) vector, and the step a few long fused loops over the lanes
# instead of many small (B, 3) and (B, 8, 8) blocks (docs/free_flight.md §8). The functions
# above on arrays are the same equations; they serve the saved samples and the metrics.
class ScalarAux(NamedTuple):
    """:class:`Aux` on scalars: the arm controller's flat state, the rotors' lagged thrusts
    (k), the joints' lagged torques (2) and the flight controller's state, each a tuple (()
    without)."""

    ctrl: tuple
    thrust: tuple
    arm: tuple = ()
    flight: tuple = ()


def _aux_scalars(aux: Aux) -> ScalarAux:
    unpack = lambda a: () if isinstance(a, tuple) else tuple(a[i] for i in range(a.shape[0]))  # noqa: E731
    return ScalarAux(
        flatten_scalars(aux.ctrl), unpack(aux.thrust), unpack(aux.arm), tuple(aux.flight)
    )


def _aux_arrays(z: ScalarAux, like: Aux) -> Aux:
    stack = lambda v, a: a if isinstance(a, tuple) else jnp.stack(v)  # noqa: E731
    flight = tuple(sm.to_value(e, a) for e, a in zip(z.flight, like.flight))
    return Aux(
        unflatten_scalars(z.ctrl, like.ctrl),
        stack(z.thrust, like.thrust),
        stack(z.arm, like.arm),
        flight,
    )


def _limited_scalars(sc: FreeFlightScenario, tau, ds, prev=None, Tc=None):
    """:func:`_limited` on scalars: ``tau`` a 2-tuple, ``ds`` the flat state rate."""
    if sc.actuator is None:
        return tau, ds
    u = sc.actuator.limit(tau, prev, Tc)
    return tuple(u), sc.arm.integral_rate(ds, tau, u)


def _scalar_inputs(sc, sf, t, x: fs.ScalarState, z: ScalarAux, at=None, held=None, arm_held=None):
    """:func:`_inputs` on scalars: an :class:`Inputs` of tuples of scalars; ``sf`` the robot's
    :class:`~ara_jax.model.floating_scalar.ScalarFlyer`. A held flight command freezes the
    flight controller's state (its rate zero: it moved at the sample)."""
    darm = ()
    if arm_held is not None:
        tau, dctrl = arm_held, (0.0,) * len(z.ctrl)
    else:
        tau, ds = sc.arm.scalar_call(t, x.q, x.dq, sc.reference.scalars(t), z.ctrl)
        tau, dctrl = _limited_scalars(sc, tau, ds)
    if sc.actuator is not None and sc.actuator.time_constant is not None:
        darm = sc.actuator.lag_rate(tau, z.arm)  # the motor lag: the joints get its output
        tau = z.arm
    net = tuple(tau[k] - sc.disturbance.friction(x.dq[k], k) for k in range(len(tau)))
    if held is None:
        cmd, dflight = sc.flight.scalar_step(t, x, net, at, z.flight)
    else:
        cmd, dflight = held, (0.0,) * len(z.flight)
    clipped = tuple(jnp.clip(cmd[j], 0.0, sc.thrust_max[j]) for j in range(len(cmd)))
    if sc.time_constant is None:
        thrust, dthrust = clipped, ()
    else:
        thrust = z.thrust
        dthrust = tuple((c - f) / sc.time_constant for c, f in zip(clipped, thrust))
    return Inputs(tau, net, dctrl, cmd, thrust, (dthrust, darm, tuple(dflight)))


def free_field_scalar(sc, sf, t, x: fs.ScalarState, z: ScalarAux, held=None, arm_held=None):
    """:func:`free_field` on scalars: ``((dv, dw, ddq), daux)``, tuples; ``sf`` the robot as
    :func:`~ara_jax.model.floating_scalar.unpack` gives it, ``held`` a k-tuple and
    ``arm_held`` a 2-tuple where a sampled controller holds its command (else None)."""
    at = fs.terms(sf, x) if sc.shared_model else None
    u = _scalar_inputs(sc, sf, t, x, z, at, held, arm_held)
    net, dctrl, thrust, rates = u.net, u.dctrl, u.thrust, u.rates
    dthrust, darm, dflight = rates
    R = fs.rotation(x.quat) if at is None else at.R
    wind = sc.wind
    Fe = tuple(
        wind.force[i]
        + wind.gust_amplitude[i]
        * sincos_vectorised(2.0 * jnp.pi * wind.gust_frequency_hz[i] * t)[0]
        for i in range(3)
    )
    Fw = sm.mtv(R, Fe)  # body axes, at the body's centre of mass
    n_b, f_b = sc.rotors.scalar_wrench(thrust)
    com = sm.unpack_vector(sc.robot.body.com)
    u = sm.vadd(n_b, sm.cross(com, Fw)) + sm.vadd(f_b, Fw) + tuple(net)
    if sc.tip_wrench:
        # What the end effector holds pushes back with minus disturbance.wrench (free_field).
        frames = at.frames if at is not None else fs.joint_frames(sf, fs.cos_sin(x.q))
        zero = (0.0,) * len(u)
        mw = tuple(-sc.disturbance.wrench[i] for i in range(6))
        tip = fs.inverse_dynamics(sf, frames, R, zero, zero, gravity=False, tip_wrench=mw)
        u = tuple(sm.sub(a, b) for a, b in zip(u, tip))
    return fs.accelerations(sf, x, u, at=at), ScalarAux(tuple(dctrl), dthrust, darm, dflight)


def _arm_sample(sc: FreeFlightScenario, t, x: FreeState, aux: Aux, n, prev, hold: int, dt):
    """A sampled arm controller at step ``n`` (every ``hold``-th step a sample instant, the
    period ``Tc = hold dt``): there, the sensor's reading of the arm (``sc.sensor``: noise,
    quantisation, the velocity estimate, as on a prescribed base), the controller's torque from
    it, limited against the last sample's limited command (the slew limit), and one Euler step
    of its state over ``Tc`` (after the anti-windup), as the prescribed loop's sampled
    controller; between samples the state and the command as they were. ``prev``: ``(the last
    limited command (2,), the sensor's estimator state: (last measured angle, filtered
    difference) or ())``. Returns ``(aux, (the command in force, the estimator's state))``."""
    now = n % hold == 0
    Tc = dt * hold
    prev, sens = prev
    q, dq = x.q, x.dq
    if sc.sensor is not None:
        meas_prev, filt_prev = sens
        q_m, dq_m, q_p, filt = sc.sensor.measure(
            n // hold, (q[0], q[1]), (dq[0], dq[1]), meas_prev, filt_prev, Tc, n == 0
        )
        q, dq = jnp.stack(q_m), jnp.stack(dq_m)
        sens = tuple(
            tuple(jnp.where(now, a, b) for a, b in zip(new, old))
            for new, old in ((q_p, meas_prev), (filt, filt_prev))
        )
    tau, dctrl = sc.arm(t, q, dq, sc.reference(t), aux.ctrl)
    u, ds = _limited(sc, tau, dctrl, prev, Tc)
    s = flatten_scalars(aux.ctrl)
    new = unflatten_scalars(tuple(a + Tc * d for a, d in zip(s, ds)), aux.ctrl)
    ctrl = jax.tree_util.tree_map(lambda a, b: jnp.where(now, a, b), new, aux.ctrl)
    return aux._replace(ctrl=ctrl), (jnp.where(now, u, prev), sens)


def _start(sc: FreeFlightScenario, dt: float, arm_hold_steps: int | None):
    """``(aux0, arm0)``: what moves with the robot at the start (:class:`Aux`) and the arm's
    sampled controller's carry (its previous command and the sensor's memory; () when it runs
    continuously). The rotors start at what the controller asks (a robot already flying), the
    arm's motor lag at zero torque, as the prescribed loop's does."""
    dtype = jnp.result_type(sc.x0.v)
    k = sc.rotors.positions.shape[0]
    lag0 = () if sc.time_constant is None else jnp.zeros(k, dtype)
    arm_lag = sc.actuator is not None and sc.actuator.time_constant is not None
    flight0 = tuple(jnp.asarray(a, dtype) for a in sc.flight.init(sc.x0))
    aux0 = Aux(sc.arm.init(dtype), lag0, jnp.zeros(2, dtype) if arm_lag else (), flight0)
    arm_sampled = arm_hold_steps is not None
    t0 = jnp.zeros((), dtype)
    n0 = jnp.zeros((), jnp.int32)
    if sc.sensor is not None and not arm_sampled:
        raise ValueError("a sensor reads the arm at its controller's samples: give arm_hold_steps")
    z2 = (jnp.zeros((), dtype), jnp.zeros((), dtype))
    arm0 = (jnp.zeros(2, dtype), (z2, z2) if sc.sensor is not None else ()) if arm_sampled else ()
    if sc.time_constant is not None:
        # The rotors' first thrust with the arm's first command as the loop will give it.
        start = aux0._replace(thrust=jnp.zeros(k, dtype))
        first_cmd = None
        if arm_sampled:
            start, (first_cmd, _) = _arm_sample(sc, t0, sc.x0, start, n0, arm0, arm_hold_steps, dt)
        cmd0 = _inputs(sc, t0, sc.x0, start, arm_held=first_cmd).cmd
        aux0 = aux0._replace(thrust=jnp.clip(cmd0, 0.0, sc.thrust_max))
    return aux0, arm0


def _robot_at(sc: FreeFlightScenario):
    """``sf_at(t)``: the robot's scalars (:func:`~ara_jax.model.floating_scalar.unpack`) at time
    ``t``: the scenario's robot, or with a payload step the robot carrying ``payload_step.mass``
    from ``payload_step.time`` on (each scalar that the payload moves selected by the time; the
    chain's literal zeros stay literals)."""
    sf = fs.unpack(sc.robot)
    step = sc.payload_step
    if sc.shared_model:  # no payload step
        return lambda t: sf
    after = fs.unpack(eqx.tree_at(lambda r: r.chain.payload_mass, sc.robot, step.mass))

    def pick(a, b, now):
        literal = isinstance(a, float) and isinstance(b, float) and a == b
        return a if a is b or literal else jnp.where(now, b, a)

    return lambda t: jax.tree_util.tree_map(lambda a, b: pick(a, b, t >= step.time), sf, after)


def simulate_free(
    sc: FreeFlightScenario, dt: float, steps: int, save_every: int, hold_steps=None,
    arm_hold_steps: int | None = None, solver: ManifoldRK = MANIFOLD["rk4"],
    compensated: bool = False,
):  # fmt: skip
    """Run ``steps`` steps of ``dt`` (s), saving every ``save_every`` steps (the start too):
    a :class:`FreeTrajectory` of ``steps // save_every + 1`` samples.

    ``hold_steps``: None, the flight controller runs continuously (at every Runge-Kutta
    stage); else (an int, traced or not: every rate is one program) it is sampled at the start
    of every ``hold_steps``-th step, from the state there, and its command held in between
    (zero-order hold, ``flight.rate_hz = 1 / (hold_steps dt)``). ``arm_hold_steps`` the same
    for the arm's controller (``controller.control_rate_hz``; :func:`_arm_sample`), its first
    sample's previous command zero (the slew limit's start, as on a prescribed base).

    ``solver``: the manifold Runge-Kutta step (:data:`~.solvers.MANIFOLD`: Euler, Heun, RK4);
    ``compensated``: its vector states accumulated by two-sum (``sim.precision =
    "compensated"``, a float32 scenario), and the time read off the step count (one rounding,
    as the prescribed loop's) instead of summed step by step."""
    dtype = jnp.result_type(sc.x0.v)
    k = sc.rotors.positions.shape[0]
    sampled = hold_steps is not None
    arm_sampled = arm_hold_steps is not None
    t0 = jnp.zeros((), dtype)
    n0 = jnp.zeros((), jnp.int32)
    aux0, arm0 = _start(sc, dt, arm_hold_steps)

    def commands(t, x, aux, n, held, arm_held):
        """The commands in force over the step from here: a sampled controller's renewed at its
        sample instant (n a multiple of its hold), as the step will renew it."""
        if arm_sampled:
            aux, arm_held = _arm_sample(sc, t, x, aux, n, arm_held, arm_hold_steps, dt)
        arm = arm_held[0] if arm_sampled else None
        if sampled:
            now_in = _inputs(sc, t, x, aux, arm_held=arm)
            fresh, dflight = now_in.cmd, now_in.rates[2]
            now = n % hold_steps == 0
            held = jnp.where(now, fresh, held)
            # The flight controller's state: one Euler step over the sample period, there.
            Tc = dt * hold_steps
            flight = tuple(jnp.where(now, a + Tc * d, a) for a, d in zip(aux.flight, dflight))
            aux = aux._replace(flight=flight)
        return aux, held, arm_held, (held if sampled else None), arm

    def sample(t, x, aux, n, held, arm_held):
        aux, _, _, h, arm = commands(t, x, aux, n, held, arm_held)
        u = _inputs(sc, t, x, aux, held=h, arm_held=arm)
        tau, cmd, thrust = u.tau, u.cmd, u.thrust
        if sc.plant is None:
            return t, x, thrust, cmd, tau, None
        view = _ArmView(sc.plant, sc.arm, sc.reference)
        return t, x, thrust, cmd, tau, diagnostics(view, t, _ArmState(x.q, x.dq, aux.ctrl))

    sf_at = _robot_at(sc)
    h_dt = jnp.asarray(dt, dtype)

    def one(carry, _):
        # The state and the moving auxiliaries on scalars; a sampled controller's renewal reads
        # them as arrays (once a step, at its sample instant).
        t, xs, zs, n, held, arm_held, lo = carry
        if sampled or arm_sampled:
            x, aux = fs.pack_state(xs, sc.x0), _aux_arrays(zs, aux0)
            aux, held, arm_held, h, arm = commands(t, x, aux, n, held, arm_held)
            zs = _aux_scalars(aux)
            h = None if h is None else sm.unpack_vector(h)
            arm = None if arm is None else sm.unpack_vector(arm)
        else:
            h = arm = None
        field = lambda y, z, c: free_field_scalar(sc, sf_at(t + c), t + c, y, z, h, arm)  # noqa: E731
        if compensated:
            xs, zs, lo = solver.compensated_step(field, xs, zs, h_dt, lo)
            t_next = (n + 1).astype(dtype) * h_dt
        else:
            xs, zs = solver.step(field, xs, zs, h_dt)
            t_next = t + dt
        return (t_next, xs, zs, n + 1, held, arm_held, lo), None

    def block(carry, _):
        t, x, aux, n, held, arm_held, lo = carry
        inner = (t, fs.unpack_state(x), _aux_scalars(aux), n, held, arm_held, lo)
        t, xs, zs, n, held, arm_held, lo = jax.lax.scan(one, inner, None, length=save_every)[0]
        carry = (t, fs.pack_state(xs, sc.x0), _aux_arrays(zs, aux0), n, held, arm_held)
        return (*carry, lo), sample(*carry)

    held0 = jnp.zeros(k, dtype) if sampled else ()
    first = sample(t0, sc.x0, aux0, n0, held0, arm0)
    x0, aux0, held0, arm0 = batched_as((sc.x0, aux0, held0, arm0), sc.x0.v)
    lo0 = solver.zero_lo(fs.unpack_state(x0), _aux_scalars(aux0)) if compensated else ()
    carry0 = (t0, x0, aux0, n0, held0, arm0, lo0)
    _, rest = jax.lax.scan(block, carry0, None, length=steps // save_every)
    out = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), first, rest)
    return FreeTrajectory(*out)


class _ArmView(NamedTuple):
    """What :func:`~.simulate.diagnostics` reads of a scenario."""

    plant: PhysicalArm
    controller: AbstractController
    reference: SineReference


class _ArmState(NamedTuple):
    """What :func:`~.simulate.diagnostics` reads of a loop state."""

    q: Array
    dq: Array
    ctrl: object


def hover_thrust(robot: FreeFlyer, alloc: Allocation, q, dq, ddq):
    """``(u, thrust)``: :func:`hover_wrench` at ``q, dq, ddq`` (n,) and each rotor's thrust
    (k,), N, that gives its vertical force and three moments (``alloc``, least squares). The
    horizontal force the arm makes cannot come from the rotors and is left out."""
    u = hover_wrench(robot, q, dq, ddq)
    return u, alloc(u[5], u[0:3])


def reference_peaks(sc: FreeFlightScenario, t_final: float, step: float = 1e-3):
    """``(torque (n,), thrust (k,))``: the peaks over ``[0, t_final]`` (sampled every ``step``
    s) of what following the reference demands with the body held still and level: each
    joint's |torque| (the coupled inverse dynamics plus the joints' friction, N m) and each
    rotor's thrust (:func:`reference_thrust`, N). The feasibility figures
    ``reference_peak_torque`` and ``reference_peak_thrust``."""
    dtype = jnp.result_type(sc.x0.v)
    n = max(1, int(math.ceil(t_final / step)))
    ts = jnp.linspace(0.0, t_final, n + 1, dtype=dtype)
    alloc = Allocation.of(sc.rotors)

    def at(t):
        ref = sc.reference(t)
        u, thrust = hover_thrust(sc.robot, alloc, ref.qd, ref.dqd, ref.ddqd)
        return jnp.abs(u[6:] + sc.disturbance.friction(ref.dqd)), thrust

    tau, thrust = jax.vmap(at)(ts)
    return jnp.max(tau, axis=0), jnp.max(thrust, axis=0)


def hover_wrench(robot: FreeFlyer, q, dq, ddq):
    """What holds the body still and level while the arm moves with ``q, dq, ddq`` (n,): the
    coupled inverse dynamics with the body at rest, ``[n, f, tau]`` (6 + n): the moment and
    force on the body (body axes = earth axes here, N m and N) and the joint torques (N m)."""
    dtype = jnp.result_type(q)
    z6 = jnp.zeros(6, dtype)
    R = jnp.eye(3, dtype=dtype)
    return inverse_dynamics(robot, R, q, jnp.concatenate([z6, dq]), jnp.concatenate([z6, ddq]))


def reference_thrust(robot: FreeFlyer, rotors: Rotors, reference: SineReference, t):
    """Each rotor's thrust (T, k), N, that holds the body still and level at the times ``t``
    (T,) while the arm follows ``reference``: the vertical force and the three moments of
    :func:`hover_wrench` allocated to the rotors (least squares). The horizontal force the arm
    makes cannot come from the rotors (the body moves sideways instead) and is left out. Its
    maximum over a period is the feasibility figure ``reference_peak_thrust``."""
    alloc = Allocation.of(rotors)

    def at(ti):
        ref = reference(ti)
        return hover_thrust(robot, alloc, ref.qd, ref.dqd, ref.ddqd)[1]

    return jax.vmap(at)(t)


def free_outcome(sc: FreeFlightScenario, settings):
    """One run of ``sc`` under ``settings`` (a :class:`~.simulate.SimSettings`: ``dt``, the
    horizon, the saved samples, the arm's and the flight controller's rates, ``settle_time``
    and the divergence bounds): ``(metrics, trajectory)``, the metrics :func:`free_metrics`
    and :func:`joint_metrics` of the saved samples, the trajectory a :class:`FreeTrajectory`."""
    hold = settings.flight_hold_steps
    arm_hold = settings.hold_steps or None  # the arm's sampled controller (a static size)
    solver = manifold_of(settings.solver)
    tr = simulate_free(sc, settings.dt, settings.n_steps, settings.save_every, hold, arm_hold,
                       solver, settings.compensated)  # fmt: skip
    st = settings.settle_time
    S = flight_samples(tr, sc, st)  # one view for both (the reference, the end effector)
    m = free_metrics(tr, sc, st, settings.tilt_bound, settings.position_bound, samples=S)
    m.update(joint_metrics(tr, sc, st, samples=S))
    return m, tr
