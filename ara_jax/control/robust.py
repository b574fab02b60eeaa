"""Robust sliding-mode controller on a calculated model (docs/paper.md §4, Eqs. 29-34)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.dynamics import mcg
from ..model.plants import AbstractPlant
from .antiwindup import AbstractAntiWindup, NoAntiWindup
from .base import AbstractController, ControllerState, model_terms_scalar, sliding_scalars
from .sign import AbstractSign

__all__ = ["RobustController"]


class RobustController(AbstractController):
    """``tau = M_c ddq_r + C_c dq_r + G_c + K sgn(r) + Kp r + Ki int r dt`` (Eqs. 32-34).

    Gains are 2-vectors (the diagonals of the paper's diag matrices): ``Kp`` N m s/rad, ``Ki``
    N m/rad, ``K`` N m, ``mu`` 1/s. ``model`` is the controller's calculated plant (M_c, C_c, G_c).
    ``anti_windup``: what the integral of r does while the actuator limits the torque.
    """

    Kp: Float[Array, 2]
    Ki: Float[Array, 2]
    K: Float[Array, 2]
    mu: Float[Array, 2]
    model: AbstractPlant
    sign: AbstractSign
    anti_windup: AbstractAntiWindup = NoAntiWindup()

    def init(self, dtype=None):
        return ControllerState(z=jnp.zeros(2, dtype or jnp.result_type(self.Kp)), W=None)

    def scalar_call(self, t, q, dq, ref, s):
        st = sliding_scalars(self.mu, q, dq, ref)
        m = model_terms_scalar(self.model, q, dq, st.ddq_r, st.dq_r)
        tau = tuple(
            m[k] + self.K[k] * self.sign(st.r[k]) + self.Kp[k] * st.r[k] + self.Ki[k] * s[k]
            for k in range(2)
        )
        return tau, st.r  # d/dt int r = r

    def integral_rate(self, ds, tau_cmd, tau_lim):
        return (*self.anti_windup(ds[:2], tau_cmd, tau_lim, self.Ki), *ds[2:])

    def estimates(self, q, dq, state):
        return mcg(self.model, q, dq)

    @property
    def integral_gain(self):
        return self.Ki

    @property
    def sliding_gain(self):
        return self.mu
