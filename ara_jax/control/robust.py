"""Robust sliding-mode controller on a calculated model (docs/paper.md §4, Eqs. 29-34)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.dynamics import mcg
from ..model.plants import AbstractPlant
from .antiwindup import AbstractAntiWindup, NoAntiWindup
from .base import AbstractController, ControllerState, model_terms_scalar, sliding_scalars
from .kinds import (
    AbstractControllerParams,
    anti_windup_field,
    anti_windup_gain_field,
    controller_anti_windup,
    controller_model,
    controller_sign,
    gain_field,
    model_field,
    model_scale_field,
    register,
    sign_field,
    sign_width_field,
)
from .sign import AbstractSign

__all__ = ["RobustController", "RobustParams", "sliding_gains"]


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


def sliding_gains():
    """The four gains of the sliding-mode laws (Eqs. 32-34, 47), as the robust and the adaptive
    kinds declare them: ``Kp`` on r, ``Ki`` on its integral, the switching ``K`` and ``mu``."""
    return dict(
        Kp=gain_field("N m s/rad", "gain on the sliding variable r (Eq. 34)", [90.0, 90.0]),
        Ki=gain_field("N m/rad", "gain on the integral of r", [90.0, 90.0]),
        K=gain_field("N m", "switching gain, K sgn(r)", [20.0, 20.0]),
        mu=gain_field("1/s", "r = de + mu e (Eq. 30)", [3.0, 3.0], positive=True),
    )


@register
class RobustParams(AbstractControllerParams):
    """``controller.kind = "robust"``: the gains of Eq. 34, the sign, the calculated model
    (``model_scale`` times the plant without its payload, or the ``[controller.model]`` table)
    and the anti-windup of the integral of r."""

    kind = "robust"
    estimates = "model"
    Kp: Float[Array, 2] = sliding_gains()["Kp"]
    Ki: Float[Array, 2] = sliding_gains()["Ki"]
    K: Float[Array, 2] = sliding_gains()["K"]
    mu: Float[Array, 2] = sliding_gains()["mu"]
    sign: str = sign_field()
    sign_width: Float[Array, ""] = sign_width_field()
    model_scale: Float[Array, ""] = model_scale_field()
    anti_windup: str = anti_windup_field()
    anti_windup_gain: Float[Array, ""] | None = anti_windup_gain_field()
    model: object = model_field()

    def build(self, plant, dtype):
        a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        model = controller_model(self, plant, dtype)
        return RobustController(
            Kp=a(self.Kp),
            Ki=a(self.Ki),
            K=a(self.K),
            mu=a(self.mu),
            model=model,
            sign=controller_sign(self, dtype),
            anti_windup=controller_anti_windup(self, dtype),
        )
