"""PID with a filtered derivative: the baseline control researchers compare against.

``tau = Kp e + Ki z + Kd d`` per joint, with ``e = q_d - q``, ``z`` the integral of e and ``d`` the
derivative of e through a first-order low-pass filter of corner ``f_d`` (``derivative_filter_hz``,
``w_d = 2 pi f_d``): ``z' = e``, ``d' = w_d (de - d)``, ``de = dq_d - dq`` (the measured velocity
error, or the sensor's estimate of it). No model of the arm: gravity is the integral's to hold.
The integral takes the anti-windup strategies of the other kinds (``controller.anti_windup``).

Under sampled control the filter is stepped once per sample (forward Euler, as every controller
state): stable for ``w_d T < 2``, so the configuration requires ``f_d < rate / pi``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Float

from .antiwindup import AbstractAntiWindup, NoAntiWindup
from .base import AbstractController
from .kinds import (
    AbstractControllerParams,
    anti_windup_field,
    anti_windup_gain_field,
    controller_anti_windup,
    gain_field,
    register,
)

__all__ = ["PIDController", "PIDParams", "PIDState"]


class PIDState(NamedTuple):
    """``z``: the integral of e (2,), rad s; ``d``: the filtered derivative of e (2,), rad/s."""

    z: Float[Array, 2]
    d: Float[Array, 2]


class PIDController(AbstractController):
    """``tau = Kp e + Ki int e dt + Kd d``, ``d`` the low-passed de; ``Kp`` N m/rad, ``Ki``
    N m/(rad s), ``Kd`` N m s/rad, ``w_d`` (2,) rad/s the filter's corner (2 pi f_d)."""

    Kp: Float[Array, 2]
    Ki: Float[Array, 2]
    Kd: Float[Array, 2]
    w_d: Float[Array, 2]
    anti_windup: AbstractAntiWindup = NoAntiWindup()

    def init(self, dtype=None):
        dtype = dtype or jnp.result_type(self.Kp)
        return PIDState(z=jnp.zeros(2, dtype), d=jnp.zeros(2, dtype))

    def scalar_call(self, t, q, dq, ref, s):
        qd, dqd, _ = ref
        e = tuple(qd[k] - q[k] for k in range(2))
        de = tuple(dqd[k] - dq[k] for k in range(2))
        z, d = s[0:2], s[2:4]
        tau = tuple(self.Kp[k] * e[k] + self.Ki[k] * z[k] + self.Kd[k] * d[k] for k in range(2))
        dd = tuple(self.w_d[k] * (de[k] - d[k]) for k in range(2))
        return tau, (*e, *dd)

    def integral_rate(self, ds, tau_cmd, tau_lim):
        return (*self.anti_windup(ds[:2], tau_cmd, tau_lim, self.Ki), *ds[2:])

    def estimates(self, q, dq, state):
        """No model: the estimates are zero."""
        z = jnp.zeros_like(self.Kp)
        return jnp.zeros((2, 2), z.dtype), jnp.zeros((2, 2), z.dtype), z

    @property
    def integral_gain(self):
        return self.Ki


@register
class PIDParams(AbstractControllerParams):
    """``controller.kind = "pid"``: the three gains and the derivative filter's corner, per
    joint, and the anti-windup of the integral."""

    kind = "pid"
    Kp: Float[Array, 2] = gain_field("N m/rad", "proportional gain, Kp e", [1500.0, 800.0])
    Ki: Float[Array, 2] = gain_field("N m/(rad s)", "integral gain, Ki int e", [1500.0, 800.0])
    Kd: Float[Array, 2] = gain_field(
        "N m s/rad", "derivative gain, on the filtered de", [150.0, 80.0]
    )
    derivative_filter_hz: Float[Array, 2] = gain_field(
        "Hz", "the derivative's low-pass corner (sampled: below rate/pi)", [50.0, 50.0],
        positive=True,
    )  # fmt: skip
    anti_windup: str = anti_windup_field()
    anti_windup_gain: Float[Array, ""] | None = anti_windup_gain_field()

    def build(self, plant, dtype):
        a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        return PIDController(
            Kp=a(self.Kp),
            Ki=a(self.Ki),
            Kd=a(self.Kd),
            w_d=2.0 * math.pi * a(self.derivative_filter_hz),
            anti_windup=controller_anti_windup(self, dtype),
        )

    @classmethod
    def problems(cls, table: dict, cfg: dict) -> list[str]:
        control_rate_hz = float(cfg["controller.control_rate_hz"])
        f = table["derivative_filter_hz"]
        if control_rate_hz > 0 and any(2 * math.pi * x / control_rate_hz >= 2 for x in f):
            return [
                f"controller.derivative_filter_hz: expected below controller.control_rate_hz/pi "
                f"({control_rate_hz / math.pi:.4g} Hz) for a stable filter at the sample rate, "
                f"got {list(map(float, f))}"
            ]
        return []
