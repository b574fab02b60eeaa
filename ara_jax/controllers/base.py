"""The controller interface: pure functions with explicit state (like optax's init/update).

A controller maps ``(t, q, dq, reference, state)`` to the joint torque and the time derivative of
its own state (the integral of r and, for the adaptive one, the RBF weights). The closed loop
integrates that derivative (continuous control) or applies it once per sample (sampled control).
"""

from __future__ import annotations

import abc
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..model.dynamics import mcg_scalars
from ..model.plants import AbstractPlant
from .sign import AbstractSign

__all__ = [
    "AbstractController",
    "ControllerState",
    "RBFWeights",
    "Reference",
    "sliding_terms",
    "model_terms",
]


class Reference(NamedTuple):
    """Desired joint trajectory at one instant: ``qd, dqd, ddqd``, each (2,)."""

    qd: Float[Array, 2]
    dqd: Float[Array, 2]
    ddqd: Float[Array, 2]


class RBFWeights(NamedTuple):
    """Output weights of the RBF estimates: ``W_M`` (2, 2, n), ``W_C`` (2, 2, n), ``W_G`` (2, n)."""

    W_M: Float[Array, "2 2 nM"]
    W_C: Float[Array, "2 2 nC"]
    W_G: Float[Array, "2 nG"]


class ControllerState(NamedTuple):
    """``z``: the integral of r (2,), rad s; ``W``: RBF weights or None."""

    z: Float[Array, 2]
    W: RBFWeights | None


class SlidingTerms(NamedTuple):
    e: Array
    de: Array
    r: Array
    dq_r: Array
    ddq_r: Array


def sliding_terms(mu, q, dq, ref: Reference) -> SlidingTerms:
    """Sliding terms (Eqs. 29-31).

    ``e = q_d - q``, ``r = de + mu e``, ``dq_r = dq_d + mu e``, ``ddq_r = ddq_d + mu de``.
    """
    e = ref.qd - q
    de = ref.dqd - dq
    return SlidingTerms(e, de, de + mu * e, ref.dqd + mu * e, ref.ddqd + mu * de)


def model_terms(model: AbstractPlant, q, dq, a, v):
    """``M_c a + C_c v + G_c`` of a plant model at ``(q, dq)``, the 2x2 products in closed form."""
    (M11, M12, M22, _, _, G1, G2), (C11, C12, C21) = mcg_scalars(
        model.lumped_p(), model.gravity, q[0], q[1], dq[0], dq[1]
    )
    t1 = M11 * a[0] + M12 * a[1] + C11 * v[0] + C12 * v[1] + G1
    t2 = M12 * a[0] + M22 * a[1] + C21 * v[0] + G2
    return jnp.stack([t1, t2])


class AbstractController(eqx.Module):
    """Swappable controller. Concrete controllers are final."""

    sign: eqx.AbstractVar[AbstractSign]

    @abc.abstractmethod
    def init(self, dtype=None) -> ControllerState:
        """Initial controller state: zero integral (and zero RBF weights)."""

    @abc.abstractmethod
    def __call__(self, t, q, dq, ref: Reference, state: ControllerState):
        """Return ``(tau (2,), dstate)``: torque (N m) and the time derivative of ``state``."""

    @abc.abstractmethod
    def estimates(self, q, dq, state: ControllerState):
        """The controller's model ``(M_hat (2, 2), C_hat (2, 2), G_hat (2,))`` at this state."""

    @property
    def integral_gain(self):
        """``Ki`` (2,), for the Lyapunov diagnostic; zero where the controller has none."""
        return jnp.zeros(2)

    @property
    def sliding_gain(self):
        """``mu`` (2,) defining r, for the Lyapunov diagnostic."""
        return jnp.ones(2)
