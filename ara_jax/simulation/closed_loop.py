"""The closed loop as one pure vector field (a diffrax ``ODETerm``).

State: :class:`LoopState` = (q, dq, controller state, running integrals used by the metrics).
``M ddq + C dq + G = tau - tau_ext`` (Eq. 25) with ``tau`` from the controller and
``tau_ext = coulomb sgn(dq) + viscous dq + J_e^T V``.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..controllers.base import AbstractController, ControllerState
from ..controllers.sign import AbstractSign
from ..model import kinematics as kin
from ..model.base import BaseMotion, hover_base
from ..model.dynamics import bias, mcg_scalars, solve2
from ..model.plants import AbstractPlant
from .reference import SineReference

__all__ = ["Disturbance", "HoverMotion", "Scenario", "LoopState", "Quadrature", "vector_field"]


class Disturbance(eqx.Module):
    """``tau_ext = coulomb sgn(dq) + viscous dq + J_e^T wrench`` (section 7, Eqs. 19-20).

    ``coulomb`` (2,) N m; ``viscous`` (2,) N m s/rad; ``wrench`` (6,) [F (N); M (N m)] that the end
    effector exerts on the held object, earth frame; ``sign`` the friction's sign function (exact
    by default, as in the paper; smooth for gradient studies).
    """

    coulomb: Float[Array, 2]
    viscous: Float[Array, 2]
    wrench: Float[Array, 6]
    sign: AbstractSign


class HoverMotion(eqx.Module):
    """A gusting hover: each body coordinate ``A sin(2 pi f t)``; amplitudes rad and m, f in Hz."""

    euler_amplitude: Float[Array, 3]
    euler_frequency_hz: Float[Array, 3]
    position_amplitude: Float[Array, 3]
    position_frequency_hz: Float[Array, 3]

    def __call__(self, t) -> BaseMotion:
        return hover_base(
            t,
            self.euler_amplitude,
            self.euler_frequency_hz,
            self.position_amplitude,
            self.position_frequency_hz,
        )


class Scenario(eqx.Module):
    """Everything one closed-loop run needs, as a PyTree of (traceable) arrays.

    ``base`` None is a fixed, level base (closed-form dynamics); a :class:`HoverMotion` uses the
    floating-base dynamics derived by autodiff. ``q0, dq0`` (2,) are the initial state.
    """

    plant: AbstractPlant
    controller: AbstractController
    disturbance: Disturbance
    reference: SineReference
    q0: Float[Array, 2]
    dq0: Float[Array, 2]
    base: HoverMotion | None = None


class Quadrature(NamedTuple):
    """Running integrals over time, each (2,): of e^2, |e|, tau, tau^2."""

    e2: Array
    ae: Array
    tau: Array
    tau2: Array


class LoopState(NamedTuple):
    q: Float[Array, 2]
    dq: Float[Array, 2]
    ctrl: ControllerState
    quad: Quadrature


def _wrench_torque_level(l, q, V):
    """``J_e^T V`` for a fixed, level base, in scalars (earth x = x0, z = y0, y = -z0)."""
    s1, c1 = jnp.sin(q[0]), jnp.cos(q[0])
    s12, c12 = jnp.sin(q[0] + q[1]), jnp.cos(q[0] + q[1])
    a1, a2 = l[0], l[1]
    Fx, Fz, My = V[0], V[2], V[4]
    t1 = (-a1 * s1 - a2 * s12) * Fx + (a1 * c1 + a2 * c12) * Fz - My
    t2 = -a2 * s12 * Fx + a2 * c12 * Fz - My
    return jnp.stack([t1, t2])


def plant_acceleration(scenario: Scenario, t, q, dq, tau):
    """ddq (2,) of the true plant under input torque ``tau`` and the disturbance."""
    plant, dist = scenario.plant, scenario.disturbance
    tau_ext = dist.coulomb * dist.sign(dq) + dist.viscous * dq
    if scenario.base is None:
        tau_ext = tau_ext + _wrench_torque_level(plant.lengths, q, dist.wrench)
        (M11, M12, M22, Cdq1, Cdq2, G1, G2), _ = mcg_scalars(
            plant.lumped_p(), plant.gravity, q[0], q[1], dq[0], dq[1]
        )
        b = tau - tau_ext
        x1, x2 = solve2(M11, M12, M22, b[0] - Cdq1 - G1, b[1] - Cdq2 - G2)
        return jnp.stack([x1, x2])
    base = scenario.base(t)
    J_e = kin.end_effector_jacobian(plant.lengths, q, base.euler)
    tau_ext = tau_ext + J_e.T @ dist.wrench
    M, h = bias(plant, q, dq, base)
    b = tau - tau_ext - h
    x1, x2 = solve2(M[0, 0], M[0, 1], M[1, 1], b[0], b[1])
    return jnp.stack([x1, x2])


def vector_field(t, y: LoopState, args):
    """``dy/dt`` of the closed loop. ``args = (scenario, tau_hold)``.

    ``tau_hold`` None: continuous control, the controller's state is integrated. Otherwise the
    torque is held (zero-order hold of a sampled controller) and the controller's state is frozen
    between samples.
    """
    scenario, tau_hold = args
    ref = scenario.reference(t)
    if tau_hold is None:
        tau, dctrl = scenario.controller(t, y.q, y.dq, ref, y.ctrl)
    else:
        tau = tau_hold
        dctrl = jax.tree_util.tree_map(jnp.zeros_like, y.ctrl)
    ddq = plant_acceleration(scenario, t, y.q, y.dq, tau)
    e = ref.qd - y.q
    quad = Quadrature(e2=e * e, ae=jnp.abs(e), tau=tau, tau2=tau * tau)
    return LoopState(q=y.dq, dq=ddq, ctrl=dctrl, quad=quad)
