"""The drone body's prescribed motion, which the arm's base follows (docs/paper.md §3.1)."""

from __future__ import annotations

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._declare import NONNEG, KindRegistry, param

__all__ = [
    "BaseMotion",
    "HoverMotion",
    "fixed_base",
    "hover_base",
    "AbstractBaseParams",
    "FixedBaseParams",
    "HoverParams",
    "BASE_KINDS",
]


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


class AbstractBaseParams(eqx.Module):
    """The ``[base]`` table of one kind (``base.motion``), a field a key: ``build(dtype)`` makes
    the body's motion (None: a fixed base); ``problems(table, cfg)`` checks it against the
    resolved config so far (one line per problem, naming the key)."""

    kind: ClassVar[str]

    @abc.abstractmethod
    def build(self, dtype):
        """The base's motion module, every array in ``dtype`` (None for a fixed base)."""

    @classmethod
    def problems(cls, table: dict, cfg: dict) -> list[str]:
        return []


#: The base kinds by ``base.motion`` name; a fixed base by default (the paper's).
BASE_KINDS = KindRegistry("base", "motion", "fixed")


@BASE_KINDS.register
class FixedBaseParams(AbstractBaseParams):
    """``base.motion = "fixed"``: the arm's mount at rest, level (the paper's)."""

    kind = "fixed"

    def build(self, dtype):
        return None


@BASE_KINDS.register
class HoverParams(AbstractBaseParams):
    """``base.motion = "hover"``: a prescribed gusting hover, each body coordinate
    ``A sin(2 pi f t)``; it needs the physical plant (the floating-base dynamics)."""

    kind = "hover"
    euler_amplitude: Float[Array, 3] = param(
        "vec", 3, unit="rad", default=[0.05, 0.05, 0.0], doc="roll, pitch, yaw amplitude"
    )
    euler_frequency_hz: Float[Array, 3] = param(
        "vec", 3, unit="Hz", default=[0.5, 0.4, 0.3], doc="their frequencies", **NONNEG
    )
    position_amplitude: Float[Array, 3] = param(
        "vec", 3, unit="m", default=[0.05, 0.05, 0.1], doc="x, y, z amplitude"
    )
    position_frequency_hz: Float[Array, 3] = param(
        "vec", 3, unit="Hz", default=[0.3, 0.3, 0.5], doc="their frequencies", **NONNEG
    )

    def build(self, dtype):
        a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        return HoverMotion(
            euler_amplitude=a(self.euler_amplitude),
            euler_frequency_hz=a(self.euler_frequency_hz),
            position_amplitude=a(self.position_amplitude),
            position_frequency_hz=a(self.position_frequency_hz),
        )

    @classmethod
    def problems(cls, table: dict, cfg: dict) -> list[str]:
        if cfg.get("plant.model") != "physical":
            return ["base.motion: 'hover' needs plant.model = 'physical' (floating-base dynamics)"]
        return []
