"""Robust sliding-mode controller on a calculated model (READING.md §4, Eqs. 29-34)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.dynamics import mcg
from ..model.plants import AbstractPlant
from .base import AbstractController, ControllerState, model_terms, sliding_terms
from .sign import AbstractSign

__all__ = ["RobustController"]


class RobustController(AbstractController):
    """``tau = M_c ddq_r + C_c dq_r + G_c + K sgn(r) + Kp r + Ki int r dt`` (Eqs. 32-34).

    Gains are 2-vectors (the diagonals of the paper's diag matrices): ``Kp`` N m s/rad, ``Ki``
    N m/rad, ``K`` N m, ``mu`` 1/s. ``model`` is the controller's calculated plant (M_c, C_c, G_c).
    """

    Kp: Float[Array, 2]
    Ki: Float[Array, 2]
    K: Float[Array, 2]
    mu: Float[Array, 2]
    model: AbstractPlant
    sign: AbstractSign

    def init(self, dtype=None):
        return ControllerState(z=jnp.zeros(2, dtype or jnp.result_type(self.Kp)), W=None)

    def __call__(self, t, q, dq, ref, state):
        s = sliding_terms(self.mu, q, dq, ref)
        tau = (
            model_terms(self.model, q, dq, s.ddq_r, s.dq_r)
            + self.K * self.sign(s.r)
            + self.Kp * s.r
            + self.Ki * state.z
        )
        return tau, ControllerState(z=s.r, W=None)

    def estimates(self, q, dq, state):
        return mcg(self.model, q, dq)

    @property
    def integral_gain(self):
        return self.Ki

    @property
    def sliding_gain(self):
        return self.mu
