"""Baselines for comparison: PD plus gravity compensation, and computed torque."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.dynamics import mcg
from ..model.plants import AbstractPlant
from .base import AbstractController, ControllerState, model_terms
from .sign import AbstractSign

__all__ = ["PDGravityController", "ComputedTorqueController"]


class PDGravityController(AbstractController):
    """``tau = G_c(q) + Kp e + Kd de``; ``Kp`` N m/rad, ``Kd`` N m s/rad (2-vectors)."""

    Kp: Float[Array, 2]
    Kd: Float[Array, 2]
    model: AbstractPlant
    sign: AbstractSign

    def init(self, dtype=None):
        return ControllerState(z=jnp.zeros(2, dtype or jnp.result_type(self.Kp)), W=None)

    def __call__(self, t, q, dq, ref, state):
        e, de = ref.qd - q, ref.dqd - dq
        zero = jnp.zeros_like(q)
        tau = model_terms(self.model, q, zero, zero, zero) + self.Kp * e + self.Kd * de
        return tau, ControllerState(z=e, W=None)

    def estimates(self, q, dq, state):
        return mcg(self.model, q, dq)


class ComputedTorqueController(AbstractController):
    """``tau = M_c (ddq_d + Kd de + Kp e) + C_c dq + G_c`` on the controller's model.

    With an exact model the error obeys ``dde + Kd de + Kp e = 0``; ``Kp`` 1/s^2, ``Kd`` 1/s.
    """

    Kp: Float[Array, 2]
    Kd: Float[Array, 2]
    model: AbstractPlant
    sign: AbstractSign

    def init(self, dtype=None):
        return ControllerState(z=jnp.zeros(2, dtype or jnp.result_type(self.Kp)), W=None)

    def __call__(self, t, q, dq, ref, state):
        e, de = ref.qd - q, ref.dqd - dq
        a = ref.ddqd + self.Kd * de + self.Kp * e
        tau = model_terms(self.model, q, dq, a, dq)
        return tau, ControllerState(z=e, W=None)

    def estimates(self, q, dq, state):
        return mcg(self.model, q, dq)
