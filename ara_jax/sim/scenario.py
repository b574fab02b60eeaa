"""A scenario: everything one closed-loop run needs, as one PyTree (built by ``params.build``)."""

from __future__ import annotations

import equinox as eqx
from jaxtyping import Array, Float

from ..control.base import AbstractController
from ..control.reference import SineReference
from ..model.base import HoverMotion
from ..model.disturbance import Disturbance
from ..model.plants import AbstractPlant
from .hardware import Actuator, Sensor

__all__ = ["Scenario"]


class Scenario(eqx.Module):
    """Everything one closed-loop run needs, as a PyTree of (traceable) arrays.

    ``base`` None is a fixed, level base (closed-form dynamics); a :class:`HoverMotion` uses the
    floating-base dynamics derived by autodiff. ``q0, dq0`` (2,) are the initial state.
    """

    plant: AbstractPlant
    controller: AbstractController
    disturbance: Disturbance
    reference: SineReference
    q0: Float[Array, 2]
    dq0: Float[Array, 2]
    base: HoverMotion | None = None
    actuator: Actuator | None = None
    sensor: Sensor | None = None

    @property
    def sat_tracked(self) -> bool:
        """Whether the loop integrates the time each joint spends at its torque limit."""
        return self.actuator is not None and self.actuator.tau_max is not None
