"""Reference trajectories with exact derivatives."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._declare import NONNEG, param
from ..model.trig import sincos
from .base import Reference

__all__ = ["SineReference"]


class SineReference(eqx.Module):
    """Per joint ``q_d = offset + amplitude sin(2 pi f t + phase)`` (rad), each field (2,).

    The paper's section 7 uses amplitude [0.2, 0.3], f = 0.5 Hz (``sin(pi t)``), no phase or offset.
    """

    offset: Float[Array, 2] = param(unit="rad", default=[0.0, 0.0], doc="q_d's offset")
    amplitude: Float[Array, 2] = param(unit="rad", default=[0.2, 0.3], doc="q_d's amplitude")
    frequency_hz: Float[Array, 2] = param(
        unit="Hz", default=[0.5, 0.5], doc="q_d's frequency", **NONNEG
    )
    phase: Float[Array, 2] = param(unit="rad", default=[0.0, 0.0], doc="q_d's phase at t = 0")

    def scalars(self, t):
        """``(qd, dqd, ddqd)`` as 2-tuples of scalars."""
        out = []
        for k in range(2):
            w = 2.0 * jnp.pi * self.frequency_hz[k]
            arg = w * t + self.phase[k]
            s, c = sincos(arg)
            a = self.amplitude[k]
            out.append((self.offset[k] + a * s, a * w * c, -a * w * w * s))
        return tuple(tuple(o[i] for o in out) for i in range(3))

    def __call__(self, t) -> Reference:
        w = 2.0 * jnp.pi * self.frequency_hz
        arg = w * t + self.phase
        s, c = sincos(arg)
        return Reference(
            qd=self.offset + self.amplitude * s,
            dqd=self.amplitude * w * c,
            ddqd=-self.amplitude * w**2 * s,
        )
