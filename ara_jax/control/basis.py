"""The networks' bases: one registry of kinds, and the centred bases (docs/paper.md §5).

A basis kind is a class registered in :data:`BASIS_KINDS` under its ``controller.rbf.basis``
name. ``networks(rbf, mlp, dtype)`` builds the three networks' bases (M, C, G: the inputs of
:data:`RBF_INPUTS`) from the ``[controller.rbf]`` table and, for a kind with a table of its own,
the ``[controller.mlp]`` one; a basis gives ``nodes``, ``inputs`` and ``scalars(x)`` (the
features of one input, as a list of scalars: the controller's form). Every other part (the
configuration's choices, the controller, the gains file, the C export) is derived from that.

A centred basis (:class:`AbstractCentredBasis`) has one node per centre: node n's feature is a
function of the squared distance to its centre and of its width, ``xi_n(x) = mask_n *
profile(|x - c_n|^2, b_n)``, the centres, widths and active node count read from
``[controller.rbf]``. The paper's is :class:`GaussianBasis`, ``exp(-d2 / (2 b^2))``. A node mask
(1 or 0 per node) switches nodes off, so networks with different node counts share one compiled
program (the structure's maximum is the static size). The learned basis (``"mlp"``) is
``control/mlp.py``'s, with its own table; docs/howto_basis.md adds a kind.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._declare import KindRegistry

__all__ = [
    "AbstractBasis",
    "AbstractCentredBasis",
    "BASIS_KINDS",
    "GaussianBasis",
    "RBF_INPUTS",
    "RBF_NETS",
]

#: The three networks (Eqs. 45-47), inertia, Coriolis, gravity, with their inputs (q; q and dq;
#: q): the one list of them, whatever their basis.
RBF_INPUTS = {"M": 2, "C": 4, "G": 2}
RBF_NETS = tuple(RBF_INPUTS)

#: The basis kinds by ``controller.rbf.basis`` name, in registration order; the paper's
#: Gaussians are the default.
BASIS_KINDS = KindRegistry("controller.rbf", "basis", "gaussian")


class AbstractBasis(eqx.Module):
    """A basis of one network: ``nodes`` features of ``inputs`` inputs.

    ``kind`` is its ``controller.rbf.basis`` name, ``doc`` a line for the configuration's
    reference; ``centred`` says whether it reads the centres, widths and node count of
    ``[controller.rbf]`` (the gains file writes them, the tuner may tune them)."""

    kind: ClassVar[str]
    doc: ClassVar[str] = ""
    centred: ClassVar[bool] = False

    @property
    @abc.abstractmethod
    def nodes(self) -> int:
        """The features' count (a static size)."""

    @property
    @abc.abstractmethod
    def inputs(self) -> int:
        """The inputs' count (a static size)."""

    @abc.abstractmethod
    def scalars(self, x) -> list:
        """``xi(x)`` as a list of ``nodes`` scalars for a tuple of ``inputs`` input scalars."""

    def __call__(self, x):
        """Basis vector ``xi(x)``, shape (nodes,), for one input ``x`` of shape (inputs,)."""
        return jnp.stack(self.scalars(tuple(x[i] for i in range(self.inputs))))

    @classmethod
    @abc.abstractmethod
    def networks(cls, rbf, mlp, dtype) -> dict[str, AbstractBasis]:
        """The bases of the networks ``M``, ``C``, ``G`` (:data:`RBF_INPUTS`) from the
        ``[controller.rbf]`` parameters ``rbf`` and the ``[controller.mlp]`` ones ``mlp`` (None
        where the configuration has none), every array in ``dtype``."""


class AbstractCentredBasis(AbstractBasis):
    """A basis with a node per centre: ``xi_n(x) = mask_n * profile(|x - c_n|^2, b_n)``.

    ``centres`` (inputs, nodes) in the inputs' units (rad, rad/s); ``widths`` (nodes,) > 0, the
    same units; ``mask`` (nodes,) of 1.0 (on) or 0.0 (off). The node count is the static size
    of the last axis. A kind defines ``profile``."""

    centred: ClassVar[bool] = True
    centres: Float[Array, "inputs nodes"]
    widths: Float[Array, " nodes"]
    mask: Float[Array, " nodes"]

    @property
    def nodes(self) -> int:
        return len(self.widths)

    @property
    def inputs(self) -> int:
        return len(self.centres)

    @abc.abstractmethod
    def profile(self, d2, width):
        """A node's feature (scalar) at squared distance ``d2`` from its centre, ``width`` its
        width (scalars)."""

    def scalars(self, x) -> list:
        """``xi(x)`` as a list of scalars for a tuple of input scalars (the hot path)."""
        c, w, m = self.centres, self.widths, self.mask
        out = []
        for n in range(len(w)):
            d2 = (x[0] - c[0][n]) ** 2
            for i in range(1, len(c)):
                d2 = d2 + (x[i] - c[i][n]) ** 2
            out.append(m[n] * self.profile(d2, w[n]))
        return out

    @classmethod
    def networks(cls, rbf, mlp, dtype) -> dict[str, AbstractBasis]:
        """Network X's centres ``rbf.centres_X``, widths ``rbf.width_X`` (a scalar broadcasts)
        and the first ``rbf.nodes`` nodes on (every one where None)."""
        out = {}
        for net in RBF_NETS:
            c = jnp.asarray(getattr(rbf, f"centres_{net}"), dtype)
            n = c.shape[-1]
            w = jnp.broadcast_to(jnp.asarray(getattr(rbf, f"width_{net}"), dtype), (n,))
            if rbf.nodes is None:
                mask = jnp.ones((n,), dtype)
            else:
                mask = (jnp.arange(n) < rbf.nodes).astype(dtype)
            out[net] = cls(centres=c, widths=w, mask=mask)
        return out


@BASIS_KINDS.register
class GaussianBasis(AbstractCentredBasis):
    """The paper's Gaussian RBF layer (section 5, docs/paper.md §5):
    ``profile = exp(-d2 / (2 b^2))``."""

    kind = "gaussian"
    doc = "the paper's Gaussians, exp(-d2 / (2 b^2))"

    def profile(self, d2, width):
        return jnp.exp(-d2 / (2.0 * width * width))
