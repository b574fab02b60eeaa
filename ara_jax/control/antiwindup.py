"""Anti-windup of the integral of r (``z``, the ``Ki int r dt`` term of Eqs. 34 and 47).

When the actuator limits the torque (docs/actuator.md), the integral keeps growing while the
command it feeds is clipped, and the overshoot after the limit lets go grows with it. Each strategy
maps the integral's time derivative ``dz = r`` (2-tuples, rad) to the one the controller
integrates, given the commanded torque ``tau_cmd`` and the limited one ``tau_lim`` (2-tuples,
N m; equal when no limit is active):

* :class:`NoAntiWindup`: ``dz = r`` (the paper's).
* :class:`ConditionalIntegration`: ``dz = 0`` while the command is limited and ``r`` would push
  it further into the limit (``r (tau_cmd - tau_lim) > 0``), else ``r``.
* :class:`BackCalculation`: ``dz = r + (gain / Ki) (tau_lim - tau_cmd)``: the integral term
  ``Ki z`` is pulled back towards what the actuator delivers, with time constant ``1/gain`` (s).

Every strategy is a frozen PyTree; the choice is structural (it changes the compiled program), the
gain is a numeric leaf (sweepable and tunable).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = [
    "AbstractAntiWindup",
    "NoAntiWindup",
    "ConditionalIntegration",
    "BackCalculation",
    "ANTI_WINDUP_KINDS",
    "make_anti_windup",
]

ANTI_WINDUP_KINDS = ("none", "conditional", "back_calculation")


class AbstractAntiWindup(eqx.Module):
    """How the integral of r reacts to a limited torque (one interface, final subclasses)."""

    @abc.abstractmethod
    def __call__(self, dz, tau_cmd, tau_lim, Ki):
        """The integral's derivative (a 2-tuple) from ``dz = r``, the commanded and the limited
        torque (2-tuples, N m) and the integral gain ``Ki`` (2,), N m/(rad s)."""


class NoAntiWindup(AbstractAntiWindup):
    """The paper's integral: ``dz = r`` whatever the actuator does."""

    def __call__(self, dz, tau_cmd, tau_lim, Ki):
        return dz


class ConditionalIntegration(AbstractAntiWindup):
    """Stop integrating while the limit is active and r drives the command further into it."""

    def __call__(self, dz, tau_cmd, tau_lim, Ki):
        zero = dz[0] * 0.0
        return tuple(
            jnp.where(dz[k] * (tau_cmd[k] - tau_lim[k]) > 0, zero, dz[k]) for k in range(2)
        )


class BackCalculation(AbstractAntiWindup):
    """``dz = r + (gain / Ki) (tau_lim - tau_cmd)``; ``gain`` (scalar, 1/s) > 0. A joint with
    ``Ki = 0`` has no integral term to unwind and is left as it is."""

    gain: Float[Array, ""]

    def __call__(self, dz, tau_cmd, tau_lim, Ki):
        out = []
        for k in range(2):
            ki = Ki[k]
            inv = jnp.where(ki > 0, 1.0 / jnp.where(ki > 0, ki, 1.0), 0.0)
            out.append(dz[k] + self.gain * inv * (tau_lim[k] - tau_cmd[k]))
        return tuple(out)


def make_anti_windup(kind: str, gain) -> AbstractAntiWindup:
    """The strategy named by ``controller.anti_windup``; ``gain`` is read by back_calculation."""
    if kind == "none":
        return NoAntiWindup()
    if kind == "conditional":
        return ConditionalIntegration()
    if kind == "back_calculation":
        return BackCalculation(gain=gain)
    raise ValueError(f"controller.anti_windup: expected one of {ANTI_WINDUP_KINDS}, got {kind!r}")
