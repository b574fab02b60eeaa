"""Baselines for comparison: PD plus gravity compensation, and computed torque."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._declare import Derived
from ..model.dynamics import mcg
from ..model.plants import AbstractPlant
from .base import AbstractController, ControllerState, model_terms_scalar
from .kinds import (
    AbstractControllerParams,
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

__all__ = ["PDGravityController", "ComputedTorqueController", "PDParams", "ComputedTorqueParams"]

#: The baselines' damping default: critical damping of a unit inertia, 2 sqrt(Kp).
CRITICAL = Derived("2 sqrt(Kp)", lambda v: 2.0 * np.sqrt(np.asarray(v["Kp"])))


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


def _baseline(cls, p, plant, dtype):
    """A baseline controller ``cls`` of parameters ``p`` (``Kp``, ``Kd``, its model, its sign)."""
    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    model = controller_model(p, plant, dtype)
    return cls(Kp=a(p.Kp), Kd=a(p.Kd), model=model, sign=controller_sign(p, dtype))


@register
class PDParams(AbstractControllerParams):
    """``controller.kind = "pd"``: PD plus the calculated model's gravity."""

    kind = "pd"
    Kp: Float[Array, 2] = gain_field("N m/rad", "stiffness, Kp e", [90.0, 90.0])
    Kd: Float[Array, 2] = gain_field("N m s/rad", "damping, Kd de", CRITICAL)
    sign: str = sign_field()
    sign_width: Float[Array, ""] = sign_width_field()
    model_scale: Float[Array, ""] = model_scale_field()
    model: object = model_field()

    def build(self, plant, dtype):
        return _baseline(PDGravityController, self, plant, dtype)


@register
class ComputedTorqueParams(AbstractControllerParams):
    """``controller.kind = "computed_torque"``: feedback linearisation on the calculated model,
    the error obeying ``dde + Kd de + Kp e = 0`` when the model is exact."""

    kind = "computed_torque"
    estimates = "model"
    Kp: Float[Array, 2] = gain_field("1/s^2", "dde + Kd de + Kp e = 0", [90.0, 90.0])
    Kd: Float[Array, 2] = gain_field("1/s", "error damping", CRITICAL)
    sign: str = sign_field()
    sign_width: Float[Array, ""] = sign_width_field()
    model_scale: Float[Array, ""] = model_scale_field()
    model: object = model_field()

    def build(self, plant, dtype):
        return _baseline(ComputedTorqueController, self, plant, dtype)
