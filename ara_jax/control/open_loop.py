"""An open-loop torque for each joint: ``tau = tau_0 + A sin(2 pi f t)`` (N m), whatever the
arm does. No feedback: to drive the model directly (cross-checks against another simulator,
system identification, a free-flying body excited by its arm). Under sampled control the loop
holds each sample's value (zero-order hold), as for every controller.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._declare import NONNEG, param
from .base import AbstractController, ControllerState
from .kinds import AbstractControllerParams, register

__all__ = ["OpenLoopController", "OpenLoopParams"]


class OpenLoopController(AbstractController):
    """``tau_k = tau[k] + tau_amplitude[k] sin(2 pi tau_frequency_hz[k] t)``; each (2,), N m,
    N m, Hz. Its state integrates the tracking error (unused by the law; every controller of
    the prescribed loop has a state)."""

    tau: Float[Array, 2]
    tau_amplitude: Float[Array, 2]
    tau_frequency_hz: Float[Array, 2]

    def init(self, dtype=None):
        return ControllerState(z=jnp.zeros(2, dtype or jnp.result_type(self.tau)), W=None)

    def scalar_call(self, t, q, dq, ref, s):
        qd = ref[0]
        tau = tuple(
            self.tau[k]
            + self.tau_amplitude[k] * jnp.sin(2.0 * jnp.pi * self.tau_frequency_hz[k] * t)
            for k in range(2)
        )
        return tau, tuple(qd[k] - q[k] for k in range(2))

    def estimates(self, q, dq, state):
        """No model: the estimates are zero."""
        z = jnp.zeros_like(self.tau)
        return jnp.zeros((2, 2), z.dtype), jnp.zeros((2, 2), z.dtype), z


@register
class OpenLoopParams(AbstractControllerParams):
    """``controller.kind = "open_loop"``: a constant torque and a sine about it, per joint."""

    kind = "open_loop"
    reads_clock = True
    tau: Float[Array, 2] = param(unit="N m", default=[0.0, 0.0], doc="each joint's mean torque")
    tau_amplitude: Float[Array, 2] = param(
        unit="N m", default=[0.0, 0.0], doc="each joint's sine amplitude"
    )
    tau_frequency_hz: Float[Array, 2] = param(
        unit="Hz", default=[0.0, 0.0], doc="each joint's sine frequency", **NONNEG
    )

    def build(self, plant, dtype):
        a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        return OpenLoopController(
            tau=a(self.tau),
            tau_amplitude=a(self.tau_amplitude),
            tau_frequency_hz=a(self.tau_frequency_hz),
        )
