"""The closed loop as one pure vector field (a diffrax ``ODETerm``).

State: :class:`LoopState` = (q, dq, controller state, actuator lag, running integrals used by
the metrics). ``M ddq + C dq + G = tau - tau_ext`` (Eq. 25) with ``tau`` the torque the actuator
applies (the controller's command, limited and lagged by :class:`~.hardware.Actuator` when the
scenario has one) and ``tau_ext = coulomb sgn(dq) + viscous dq + J_e^T V``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._materialize import materialize
from ..control.base import (
    ControllerState,
    flatten_scalars,
    unflatten_scalars,
)
from ..model import kinematics as kin
from ..model.base import HoverMotion
from ..model.disturbance import Disturbance
from ..model.dynamics import bias, mcg_scalars, solve2
from ..model.plants import AbstractArmParameters, AbstractPlant
from ..model.trig import sincos
from .scenario import Scenario

__all__ = [
    "Disturbance",
    "HoverMotion",
    "Scenario",
    "LoopState",
    "FlatLayout",
    "Quadrature",
    "vector_field",
    "scalar_field",
    "flat_state",
    "loop_state",
    "plant_acceleration",
    "limited_command",
    "required_torque",
    "prepare",
]


class Quadrature(NamedTuple):
    """Running integrals over time, each (2,): of e^2, |e|, the applied tau, tau^2 and, with a
    torque limit, of the indicator of the limited command sitting at it (``sat``, else None)."""

    e2: Array
    ae: Array
    tau: Array
    tau2: Array
    sat: Array | None = None


class LoopState(NamedTuple):
    """``act``: the actuator lag's output torque (2,), N m, or None without a lag."""

    q: Float[Array, 2]
    dq: Float[Array, 2]
    ctrl: ControllerState
    quad: Quadrature
    act: Array | None = None


#: The flat loop state (a tuple of scalars, what the fixed-step loop carries), defined once:
#: q (2) and dq (2), the controller's state (its length depends on the controller), the running
#: integrals of :class:`Quadrature`, two scalars a field, in its field order (``sat`` only with a
#: torque limit), then the actuator lag's two states (when it has one).
ARM_STATES = 4
QUAD_STATES = 8
QUAD_E2, QUAD_AE, QUAD_TAU, QUAD_TAU2, QUAD_SAT = (2 * i for i in range(5))


class FlatLayout(NamedTuple):
    """Where each part of a flat loop state lies: ``n_ctrl`` controller scalars, ``n_act``
    actuator states (0 or 2), ``n_quad`` integrals (8, or 10 with a torque limit)."""

    n_ctrl: int
    n_act: int = 0
    n_quad: int = QUAD_STATES

    @classmethod
    def of(cls, y, scenario: Scenario) -> FlatLayout:
        """The layout of a flat state ``y`` of ``scenario``."""
        n_act = 0 if scenario.actuator is None else scenario.actuator.n_states
        n_quad = QUAD_STATES + (2 if scenario.sat_tracked else 0)
        return cls(len(y) - ARM_STATES - n_act - n_quad, n_act, n_quad)

    @property
    def ctrl(self) -> slice:
        return slice(ARM_STATES, ARM_STATES + self.n_ctrl)

    @property
    def quad(self) -> slice:
        start = ARM_STATES + self.n_ctrl
        return slice(start, start + self.n_quad)

    @property
    def act(self) -> slice:
        start = ARM_STATES + self.n_ctrl + self.n_quad
        return slice(start, start + self.n_act)


def _wrench_torque_level(l, q, V):
    """``J_e^T V`` for a fixed, level base, in scalars (earth x = x0, z = y0, y = -z0).

    Returns a 2-tuple; ``q`` may be an array or a 2-tuple.
    """
    s1, c1 = sincos(q[0])
    s12, c12 = sincos(q[0] + q[1])
    a1, a2 = l[0], l[1]
    Fx, Fz, My = V[0], V[2], V[4]
    t1 = (-a1 * s1 - a2 * s12) * Fx + (a1 * c1 + a2 * c12) * Fz - My
    t2 = -a2 * s12 * Fx + a2 * c12 * Fz - My
    return t1, t2


def plant_acceleration(scenario: Scenario, t, q, dq, tau):
    """ddq of the true plant under input torque ``tau`` and the disturbance, on 2-tuples.

    Fixed base: the closed form in scalars. Hover: the floating-base dynamics (autodiff).
    """
    plant, dist = scenario.plant, scenario.disturbance
    tau_ext = [dist.friction(dq[k], k) for k in range(2)]
    if scenario.base is None:
        w = _wrench_torque_level(plant.lengths, q, dist.wrench)
        (M11, M12, M22, Cdq1, Cdq2, G1, G2), _ = mcg_scalars(
            plant.lumped_p(), plant.gravity, q[0], q[1], dq[0], dq[1]
        )
        b1 = tau[0] - tau_ext[0] - w[0] - Cdq1 - G1
        b2 = tau[1] - tau_ext[1] - w[1] - Cdq2 - G2
        return solve2(M11, M12, M22, b1, b2)
    qa, dqa = jnp.stack(q), jnp.stack(dq)
    base = scenario.base(t)
    J_e = kin.end_effector_jacobian(plant.lengths, qa, base.euler)
    M, h = bias(plant, qa, dqa, base)
    b = jnp.stack(tau) - jnp.stack(tau_ext) - J_e.T @ jnp.asarray(dist.wrench) - h
    return solve2(M[0, 0], M[0, 1], M[1, 1], b[0], b[1])


def required_torque(scenario: Scenario, t):
    """The torque (2,), N m, that the true plant needs to follow the reference exactly at ``t``:
    its inverse dynamics at ``(q_d, dq_d, ddq_d)`` (Eq. 25 solved for tau) plus the disturbance
    there (friction at ``dq_d``, the wrench's joint torque). Above ``actuator.tau_max``, no
    controller can follow the reference."""
    plant, dist = scenario.plant, scenario.disturbance
    ref = scenario.reference(t)
    base = None if scenario.base is None else scenario.base(t)
    M, h = bias(plant, ref.qd, ref.dqd, base)
    if base is None:
        w = jnp.stack(_wrench_torque_level(plant.lengths, ref.qd, dist.wrench))
    else:
        J_e = kin.end_effector_jacobian(plant.lengths, ref.qd, base.euler)
        w = J_e.T @ jnp.asarray(dist.wrench)
    friction = dist.friction(ref.dqd)
    return M @ ref.ddqd + h + friction + w


class PreparedPlant(AbstractArmParameters):
    """A fixed-base plant reduced to scalars for the time loop: ``p`` a 5-tuple (payload
    included), ``g`` a scalar, ``l`` a 2-tuple. Internal to :func:`prepare`: what the dynamics
    read, not a plant (it has no scaled or payload-free copy)."""

    p: tuple
    g: Array
    l: tuple

    def lumped_p(self):
        return self.p

    @property
    def gravity(self):
        return self.g

    @property
    def lengths(self):
        return self.l


def _scalars(x):
    if not hasattr(x, "ndim"):
        return x
    if x.ndim == 0:
        return x
    return tuple(_scalars(x[i]) for i in range(x.shape[0]))


def _prepared_plant(plant: AbstractPlant) -> PreparedPlant:
    return PreparedPlant(p=_scalars(plant.lumped_p()), g=plant.gravity, l=_scalars(plant.lengths))


def prepare(scenario: Scenario) -> Scenario:
    """The scenario with its parameters split into scalars (nested tuples), once, before a loop.

    Under ``vmap`` each scalar is then a contiguous batch vector; indexing the (batch, n) arrays
    inside the loop instead read them strided at every step (8e6 against 5e6 trajectory-steps/s,
    measured). A module with ``scalarise = False`` (a learned basis's dense layers) keeps its
    arrays. Plants become :class:`PreparedPlant` (their lumped parameters, computed once),
    except a floating-base plant, which keeps its geometry for the autodiff dynamics.
    """
    is_plant = lambda x: isinstance(x, AbstractPlant)  # noqa: E731
    # A module that computes on whole arrays (a learned basis's layers: matrix products) says
    # so with ``scalarise = False`` and keeps its arrays.
    whole = lambda x: not getattr(x, "scalarise", True)  # noqa: E731
    ctrl = scenario.controller
    ctrl = jax.tree_util.tree_map(
        lambda x: _prepared_plant(x) if is_plant(x) else x if whole(x) else _scalars(x),
        ctrl,
        is_leaf=lambda x: is_plant(x) or whole(x),
    )
    plant = scenario.plant if scenario.base is not None else _prepared_plant(scenario.plant)
    dist = jax.tree_util.tree_map(_scalars, scenario.disturbance)
    ref = jax.tree_util.tree_map(_scalars, scenario.reference)
    act = jax.tree_util.tree_map(_scalars, scenario.actuator)
    sensor = jax.tree_util.tree_map(_scalars, scenario.sensor)
    return Scenario(
        plant=plant,
        controller=ctrl,
        disturbance=dist,
        reference=ref,
        q0=scenario.q0,
        dq0=scenario.dq0,
        base=scenario.base,
        actuator=act,
        sensor=sensor,
    )


def flat_state(y: LoopState) -> tuple:
    """The loop state as a flat tuple of scalars: q, dq, controller state, quadratures."""
    return flatten_scalars(y)


def loop_state(flat, template: LoopState) -> LoopState:
    return unflatten_scalars(flat, template)


def limited_command(scenario: Scenario, tau_cmd, ds, prev=None, Tc=None):
    """The actuator's limited command and the controller's state derivative after anti-windup.

    ``tau_cmd`` the controller's torque and ``ds`` its flat state derivative; ``prev`` the
    previous sample's limited command and ``Tc`` the sample period (for a rate limit)."""
    act = scenario.actuator
    if act is None:
        return tau_cmd, ds
    u = act.limit(tau_cmd, prev, Tc)
    return u, scenario.controller.integral_rate(ds, tau_cmd, u)


def scalar_field(t, y: tuple, args) -> tuple:
    """``dy/dt`` on the flat state (the fixed-step loop's hot path). ``args = (scenario, hold)``.

    ``hold`` None: continuous control, the controller's state is integrated. Otherwise a 2-tuple:
    the limited torque command of a sampled controller held constant (zero-order hold), its
    state frozen.
    """
    scenario, tau_hold = args
    ctrl, act = scenario.controller, scenario.actuator
    layout = FlatLayout.of(y, scenario)
    q, dq = (y[0], y[1]), (y[2], y[3])
    s = y[layout.ctrl]
    # Each stage computed once and shared (see ara_jax._materialize): ~10x faster on CPU.
    ref = materialize(scenario.reference.scalars(t), t)
    if tau_hold is None:
        if act is not None and act.rate_max is not None:
            raise ValueError("actuator.rate_max: a rate limit needs sampled control")
        tau_cmd, ds = ctrl.scalar_call(t, q, dq, ref, s)
        u, ds = limited_command(scenario, tau_cmd, ds)
    else:
        u = tau_hold
        ds = tuple(x * 0.0 for x in s)
    u = materialize(u, t)
    if layout.n_act:
        tau_a = y[layout.act]
        d_act = act.lag_rate(u, tau_a)
        tau = (tau_a[0], tau_a[1])
    else:
        d_act = ()
        tau = u
    ddq = materialize(plant_acceleration(scenario, t, q, dq, tau), t)
    e = (ref[0][0] - q[0], ref[0][1] - q[1])
    quad = (
        e[0] * e[0],
        e[1] * e[1],
        jnp.abs(e[0]),
        jnp.abs(e[1]),
        tau[0],
        tau[1],
        tau[0] * tau[0],
        tau[1] * tau[1],
    )
    if scenario.sat_tracked:
        quad = (*quad, *act.at_limit(u))
    return (dq[0], dq[1], ddq[0], ddq[1], *ds, *quad, *d_act)


def vector_field(t, y: LoopState, args):
    """``dy/dt`` of the closed loop on the structured :class:`LoopState` (for ``diffeqsolve``).

    The same equations as :func:`scalar_field`. ``args = (scenario, tau_hold)`` with ``tau_hold``
    None (continuous control) or a (2,) held torque.
    """
    scenario, tau_hold = args
    hold = None if tau_hold is None else (tau_hold[0], tau_hold[1])
    return loop_state(scalar_field(t, flat_state(y), (scenario, hold)), y)
