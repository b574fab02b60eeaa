"""Baselines for comparison: PD plus gravity compensation, and computed torque."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.dynamics import mcg
from ..model.plants import AbstractPlant
from .base import AbstractController, ControllerState, model_terms_scalar
from .sign import AbstractSign

__all__ = ["PDGravityController", "ComputedTorqueController"]


def _errors(q, dq, ref):
    qd, dqd, _ = ref
    return tuple(qd[k] - q[k] for k in range(2)), tuple(dqd[k] - dq[k] for k in range(2))


class PDGravityController(AbstractController):
    """``tau = G_c(q) + Kp e + Kd de``; ``Kp`` N m/rad, ``Kd`` N m s/rad (2-vectors).

    Its state integrates e (unused by the law; kept so every controller has one shape of state).
    """

    Kp: Float[Array, 2]
    Kd: Float[Array, 2]
    model: AbstractPlant
    sign: AbstractSign

    def init(self, dtype=None):
        return ControllerState(z=jnp.zeros(2, dtype or jnp.result_type(self.Kp)), W=None)

    def scalar_call(self, t, q, dq, ref, s):
        e, de = _errors(q, dq, ref)
        zero = (q[0] * 0.0, q[1] * 0.0)
        g = model_terms_scalar(self.model, q, zero, zero, zero)
        return tuple(g[k] + self.Kp[k] * e[k] + self.Kd[k] * de[k] for k in range(2)), e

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

    def scalar_call(self, t, q, dq, ref, s):
        e, de = _errors(q, dq, ref)
        a = tuple(ref[2][k] + self.Kd[k] * de[k] + self.Kp[k] * e[k] for k in range(2))
        return model_terms_scalar(self.model, q, dq, a, dq), e

    def estimates(self, q, dq, state):
        return mcg(self.model, q, dq)
