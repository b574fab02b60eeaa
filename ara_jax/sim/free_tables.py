"""The whole robot's own tables (a free base's ``[rotors]``, ``[wind]`` and ``[payload_step]``),
each a module of declared fields as every table of the configuration is (docs/config.md)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._declare import NONNEG, POS, param
from ..model.floating import Rotors

__all__ = ["Wind", "RotorParams", "PayloadStep"]


class Wind(eqx.Module):
    """``[wind]``: a force on the body's centre of mass, earth frame: ``force + gust_amplitude
    sin(2 pi gust_frequency_hz t)`` (each (3,), N, N, Hz)."""

    force: Float[Array, 3] = param(
        "vec", 3, unit="N", default=[0.0, 0.0, 0.0], doc="steady force on the body, earth frame"
    )
    gust_amplitude: Float[Array, 3] = param(
        "vec", 3, unit="N", default=[0.0, 0.0, 0.0], doc="the gust's amplitude per earth axis"
    )
    gust_frequency_hz: Float[Array, 3] = param(
        "vec", 3, unit="Hz", default=[0.0, 0.0, 0.0], doc="the gust's frequency", **NONNEG
    )

    def __call__(self, t):
        return self.force + self.gust_amplitude * jnp.sin(2.0 * jnp.pi * self.gust_frequency_hz * t)


def _octo(radius: float) -> list[list[float]]:
    ang = np.arange(8) * np.pi / 4 + np.pi / 8
    return np.round(np.stack([radius * np.cos(ang), radius * np.sin(ang), 0 * ang], 1), 12).tolist()


class RotorParams(eqx.Module):
    """``[rotors]``: the layout (``positions`` (k, 3) m, body coordinates; ``spin`` (k,) +1 or
    -1; ``yaw_coefficient`` m, docs/free_flight.md §6), each rotor's thrust limit and an
    optional first-order lag of every thrust. The defaults are the ``heavy`` robot's eight
    rotors 1.2 m out, 55 N each (docs/free_flight.md §9)."""

    positions: Float[Array, "k 3"] = param(
        "points", None, unit="m", default=_octo(1.2), doc="one [x, y, z] per rotor, body coords"
    )
    spin: Float[Array, " k"] = param(
        "per_rotor", None, default_text="alternating: +1, -1, +1, ...",
        doc="+1 or -1 per rotor (the sign of its yaw torque)",
    )  # fmt: skip
    yaw_coefficient: Float[Array, ""] = param(
        "float", unit="m", default=0.016, doc="yaw torque per newton of thrust", **NONNEG
    )
    thrust_max: Float[Array, " k"] = param(
        "per_rotor", None, unit="N", default=55.0, doc="thrust clipped to [0, thrust_max]", **POS
    )
    time_constant: Float[Array, ""] | None = param(
        "float", optional=True, unit="s", default_text="none (no lag)",
        doc="first-order lag of each thrust; at least 5 sim.dt", **POS,
    )  # fmt: skip

    def build(self, dtype):
        """``(Rotors, thrust_max (k,), time_constant or None)`` in ``dtype``."""
        a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        pos = a(self.positions)
        k = pos.shape[0]
        rotors = Rotors(pos, jnp.broadcast_to(a(self.spin), (k,)), a(self.yaw_coefficient))
        tc = None if self.time_constant is None else a(self.time_constant)
        return rotors, jnp.broadcast_to(a(self.thrust_max), (k,)), tc


class PayloadStep(eqx.Module):
    """``[payload_step]``: the payload changing in flight, a pick-up or a drop: from ``time``
    (s) on, the mass at the arm's tip is ``mass`` (kg) instead of ``plant.payload_mass``. The
    plant changes; the controllers are not told (the flight controller keeps its model of the
    robot before the step, the arm's controller adapts or not as its kind does). No step
    unless both are given."""

    time: Float[Array, ""] | None = param(
        "float", optional=True, unit="s", default_text="none (no step)",
        doc="when the payload changes", **POS,
    )  # fmt: skip
    mass: Float[Array, ""] | None = param(
        "float", optional=True, unit="kg", default_text="none (no step)",
        doc="the payload from payload_step.time on", **NONNEG,
    )  # fmt: skip

    @property
    def given(self) -> bool:
        """Whether there is a step (both keys given: structural)."""
        return self.time is not None and self.mass is not None
