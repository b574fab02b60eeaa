"""The drone body's prescribed motion, which the arm's base follows (docs/paper.md §3.1)."""

from __future__ import annotations

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._declare import NONNEG, POS, KindRegistry, param
from .floating import FreeBody

__all__ = [
    "BaseMotion",
    "HoverMotion",
    "fixed_base",
    "hover_base",
    "AbstractBaseParams",
    "FixedBaseParams",
    "HoverParams",
    "FreeBaseParams",
    "spd_problem",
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
    #: The loop that runs it, by name (``sim/loops.py::LOOPS``): the arm's closed loop on a
    #: prescribed motion, or the whole robot's (``"coupled"``: its motion is the coupled
    #: model's; ``build`` then makes the body, :class:`~.floating.FreeBody`).
    loop: ClassVar[str] = "prescribed"
    #: The tables of the parameter tree it needs beyond every base's (by name: ``[rotors]``,
    #: ``[wind]``, ``[flight]`` for the whole robot); the configuration reads them only for a
    #: kind that names them, and a ``[flight]`` table under another kind is an error.
    tables: ClassVar[tuple[str, ...]] = ()
    #: The ``[initial]`` keys of its own state beyond the arm's (the body's position, attitude
    #: and rates for the whole robot), read only for this kind.
    initial: ClassVar[tuple[str, ...]] = ()
    #: Its loop steps on scalars (``model/floating_scalar.py``), which XLA's CPU backend fuses
    #: well only with multi-output fusion: the command starts with that option for it
    #: (``app/_xla.py``).
    scalar_step: ClassVar[bool] = False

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


def spd_problem(key: str, inertia) -> str | None:
    """A one-line problem when ``inertia`` (3, 3) is not a rotational inertia: not symmetric,
    not positive definite, or its principal values break the triangle inequality (no mass
    distribution has them); None when it is one."""
    J = np.asarray(inertia, dtype=float)
    J = np.diag(J) if J.ndim == 1 else J
    if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(J).max())):
        return f"{key}: expected a symmetric matrix, got {J.tolist()}"
    lam = np.linalg.eigvalsh(J)
    if lam[0] <= 0.0:
        return f"{key}: expected a positive definite matrix, its eigenvalues are {lam.tolist()}"
    if lam[2] > lam[0] + lam[1] * (1.0 + 1e-9):
        return (
            f"{key}: principal values {lam.tolist()} break the triangle inequality "
            "(the largest is at most the sum of the others for any body)"
        )
    return None


@BASE_KINDS.register
class FreeBaseParams(AbstractBaseParams):
    """``base.motion = "free"``: a rigid body in six degrees of freedom carrying the arm, lifted
    by ``[rotors]`` under a ``[flight]`` controller (docs/free_flight.md). The defaults are the
    ``heavy`` robot of docs/free_flight.md §9: a 16 kg hub-and-motors body whose eight rotors
    (the ``[rotors]`` defaults) hover case 7.2's reference with a 2 kg payload."""

    kind = "free"
    loop = "coupled"
    tables = ("rotors", "wind", "flight", "payload_step")
    initial = ("base_position", "base_euler", "base_velocity", "base_rates")
    scalar_step = True
    mass: Float[Array, ""] = param(
        "float", unit="kg", default=16.0, doc="the body's mass, the arm's not included", **POS
    )
    inertia: Float[Array, "3 3"] = param(
        "inertia", None, unit="kg m^2", default=[3.8, 3.8, 7.3], **POS,
        doc="about the body's centre of mass, body axes (3 values: the diagonal)",
    )  # fmt: skip
    com: Float[Array, 3] = param(
        "vec", 3, unit="m", default=[0.0, 0.0, 0.0], doc="the body's centre of mass, body coords"
    )

    def build(self, dtype):
        a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        J = a(self.inertia)
        J = jnp.diag(J) if J.ndim == 1 else J  # principal values, or the whole matrix
        return FreeBody(mass=a(self.mass), inertia=J, com=a(self.com))

    @classmethod
    def problems(cls, table: dict, cfg: dict) -> list[str]:
        out = []
        if cfg.get("plant.model") != "physical":
            out.append("base.motion: 'free' needs plant.model = 'physical' (the coupled model)")
        bad = spd_problem("base.inertia", table["inertia"])
        return out + ([bad] if bad else [])
