"""Gaussian radial basis functions (docs/paper.md §5).

``xi_n(x) = exp(-|x - c_n|^2 / (2 b_n^2))`` for node n, ``c_n`` one entry per input. A node mask
(1 or 0 per node) switches nodes off, so networks with different node counts share one compiled
program (the structure's maximum is the static size).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["GaussianBasis", "RBF_INPUTS", "RBF_NETS"]

#: The three networks (Eqs. 45-47), inertia, Coriolis, gravity, with their inputs (q; q and dq;
#: q): the one list of them, whatever their basis.
RBF_INPUTS = {"M": 2, "C": 4, "G": 2}
RBF_NETS = tuple(RBF_INPUTS)


class GaussianBasis(eqx.Module):
    """One Gaussian RBF layer.

    ``centres`` (inputs, nodes); ``widths`` (nodes,) > 0; ``mask`` (nodes,) of 1.0 (on) or 0.0
    (off).
    The node count is the static size of the last axis.
    """

    centres: Float[Array, "inputs nodes"]
    widths: Float[Array, " nodes"]
    mask: Float[Array, " nodes"]

    @property
    def nodes(self) -> int:
        return len(self.widths)

    @property
    def inputs(self) -> int:
        return len(self.centres)

    def __call__(self, x):
        """Basis vector ``xi(x)``, shape (nodes,), for one input ``x`` of shape (inputs,)."""
        return jnp.stack(self.scalars(tuple(x[i] for i in range(self.inputs))))

    def scalars(self, x) -> list:
        """``xi(x)`` as a list of scalars for a tuple of input scalars (the hot path)."""
        c, w, m = self.centres, self.widths, self.mask
        out = []
        for n in range(len(w)):
            d2 = (x[0] - c[0][n]) ** 2
            for i in range(1, len(c)):
                d2 = d2 + (x[i] - c[i][n]) ** 2
            out.append(m[n] * jnp.exp(-d2 / (2.0 * w[n] * w[n])))
        return out
