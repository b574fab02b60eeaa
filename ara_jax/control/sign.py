"""Sign functions for the switching terms ``K sgn(r)`` (swappable, one interface)."""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = [
    "AbstractSign",
    "ExactSign",
    "SatSign",
    "TanhSign",
    "make_sign",
    "SIGN_KINDS",
    "SMOOTH_SIGNS",
]


class AbstractSign(eqx.Module):
    """A sign function; ``width`` (>0) is the boundary layer of the smooth ones.

    Every concrete sign carries a ``width`` leaf, so signs of one kind share one PyTree structure
    and a sweep can vary the width without recompiling.
    """

    width: eqx.AbstractVar[Float[Array, ""]]

    @abc.abstractmethod
    def __call__(self, x):
        """Elementwise sign-like value in [-1, 1]."""


class ExactSign(AbstractSign):
    """``sgn`` with ``sgn(0) = 0``, the paper's (Eqs. 33-34); its gradient is zero."""

    width: Float[Array, ""]

    def __call__(self, x):
        return jnp.sign(x)


class SatSign(AbstractSign):
    """Saturation ``clip(x / width, -1, 1)``: linear inside the boundary layer."""

    width: Float[Array, ""]

    def __call__(self, x):
        return jnp.clip(x / self.width, -1.0, 1.0)


class TanhSign(AbstractSign):
    """``tanh(x / width)``: smooth everywhere, what gradients through the loop need."""

    width: Float[Array, ""]

    def __call__(self, x):
        return jnp.tanh(x / self.width)


#: The sign kinds by name ("sign" is the paper's spelling of "exact"): the one list of them.
SIGN_KINDS = {"exact": ExactSign, "sign": ExactSign, "sat": SatSign, "tanh": TanhSign}
#: The kinds with a width (smooth, differentiable).
SMOOTH_SIGNS = tuple(k for k, cls in SIGN_KINDS.items() if cls is not ExactSign)


def make_sign(kind: str, width=0.05) -> AbstractSign:
    """The sign function called ``kind`` ("sign"/"exact", "sat", "tanh") with its width."""
    try:
        cls = SIGN_KINDS[kind]
    except KeyError:
        raise ValueError(f"sign: expected one of {sorted(SIGN_KINDS)}, got {kind!r}") from None
    return cls(width=jnp.asarray(width))
