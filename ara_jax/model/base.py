"""The drone body's prescribed motion, which the arm's base follows (docs/paper.md §3.1)."""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["BaseMotion", "HoverMotion", "fixed_base", "hover_base"]


class BaseMotion(NamedTuple):
    """The body's state at one instant, each field a 3-vector.

    ``p, dp, ddp``: position of the body origin in the earth frame and its first and second time
    derivatives (m, m/s, m/s^2). ``euler, deuler, ddeuler``: ``[phi, theta, psi]`` as in Eq. 1 and
    their derivatives (rad, rad/s, rad/s^2).
    """

    p: Float[Array, 3]
    dp: Float[Array, 3]
    ddp: Float[Array, 3]
    euler: Float[Array, 3]
    deuler: Float[Array, 3]
    ddeuler: Float[Array, 3]


def fixed_base(dtype=None) -> BaseMotion:
    """A base at rest at the origin, level: the fixed-base case."""
    z = jnp.zeros(3, dtype=dtype or jnp.result_type(float))
    return BaseMotion(z, z, z, z, z, z)


def hover_base(t, euler_amplitude, euler_frequency_hz, position_amplitude, position_frequency_hz):
    """A gusting hover: every coordinate is ``A sin(2 pi f t)`` with exact derivatives.

    Amplitudes in rad and m, frequencies in Hz, each a 3-vector; ``t`` scalar, s.
    """
    we = 2.0 * jnp.pi * euler_frequency_hz
    wp = 2.0 * jnp.pi * position_frequency_hz
    se, ce = jnp.sin(we * t), jnp.cos(we * t)
    sp, cp = jnp.sin(wp * t), jnp.cos(wp * t)
    return BaseMotion(
        p=position_amplitude * sp,
        dp=position_amplitude * wp * cp,
        ddp=-position_amplitude * wp**2 * sp,
        euler=euler_amplitude * se,
        deuler=euler_amplitude * we * ce,
        ddeuler=-euler_amplitude * we**2 * se,
    )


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
