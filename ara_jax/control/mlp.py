"""A learned basis for the adaptive controller: a small MLP per network (docs/learned.md).

The adaptive laws of section 5 (Eqs. 45-47) need of the basis only that it is a bounded function
of the network's inputs: the output weights adapt as ``dW = Gamma xi(x) r^T`` whatever ``xi``
is. ``controller.rbf.basis = "mlp"`` replaces each Gaussian layer by ``xi(x) = out(W_L h_L +
b_L)``, ``h_{l+1} = act(W_l h_l + b_l)``, ``h_0 = x`` (the network's inputs, q or [q; dq]),
whose last layer ``out`` is bounded (the logistic sigmoid, in (0, 1) as the Gaussians are, or
tanh, in (-1, 1)): ``|xi_n(x)| < 1`` for every x, so the bound the stability argument needs
(docs/learned.md#bound) holds everywhere, whatever the weights. The ``nodes`` outputs are adapted
online by the laws as they are; the hidden weights are fixed during a run and learned offline
(``tune.params = ["controller.mlp"]``).

The three networks' weights are one flat leaf ``weights`` (P,) of the parameter tree, in the
order of :func:`layout`: network M, C, G; in each, layer by layer, ``W_l`` (out, in) in C order
then ``b_l`` (out,). Its default is drawn from ``seed`` (LeCun normal times ``init_scale``, zero
biases), reproducibly with NumPy's generator.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._declare import POS, Derived, choice, param, structure
from .basis import BASIS_KINDS, RBF_INPUTS, AbstractBasis

__all__ = [
    "ACTIVATIONS",
    "OUTPUTS",
    "Dense",
    "MLPBasis",
    "MLPParams",
    "layout",
    "n_weights",
    "init_weights",
    "mlp_basis",
    "net_slices",
]

#: The hidden layers' activations (jax.nn's), by name.
ACTIVATIONS = {
    "tanh": jnp.tanh,
    "silu": jax.nn.silu,
    "gelu": lambda x: jax.nn.gelu(x, approximate=True),
    "relu": jax.nn.relu,
    "softplus": jax.nn.softplus,
}
#: The output layer's bounded functions: the features' range is (0, 1) or (-1, 1).
OUTPUTS = {"sigmoid": jax.nn.sigmoid, "tanh": jnp.tanh}
#: A layer's function by its name: an activation, or ``bounded_<output>`` for the last layer.
FUNCTIONS = {**ACTIVATIONS, **{f"bounded_{k}": f for k, f in OUTPUTS.items()}}


class Dense(eqx.Module):
    """One layer ``f(W h + b)``: ``W`` (out, in), ``b`` (out,), ``f`` by name (static, a key of
    :data:`FUNCTIONS`)."""

    W: Float[Array, "out inp"]
    b: Float[Array, " out"]
    fn: str = eqx.field(static=True)
    #: The simulation keeps this layer's arrays whole (a matrix product), where it splits the
    #: controller's other parameters into scalars before the loop (``sim.closed_loop.prepare``).
    scalarise: ClassVar[bool] = False

    def __call__(self, h):
        return FUNCTIONS[self.fn](self.W @ h + self.b)


@BASIS_KINDS.register
class MLPBasis(AbstractBasis):
    """A basis made of layers applied in turn to the input (inputs,); the last one's outputs are
    the features (nodes,). Any layer with ``__call__(h)`` may stand in the chain (a Gaussian RBF
    layer too: that is how the tests check that the controller's path through this class is the
    Gaussian controller's, bit for bit). ``controller.rbf.basis = "mlp"``: its structure and
    weights are the ``[controller.mlp]`` table's."""

    kind = "mlp"
    doc = "a learned MLP per network ([controller.mlp])"
    layers: tuple
    n_in: int = eqx.field(static=True)
    n_out: int = eqx.field(static=True)

    @property
    def nodes(self) -> int:
        return self.n_out

    @property
    def inputs(self) -> int:
        return self.n_in

    def __call__(self, x):
        """Features ``xi(x)``, shape (nodes,), for one input ``x`` (inputs,)."""
        h = x
        for layer in self.layers:
            h = layer(h)
        return h

    def scalars(self, x) -> list:
        """``xi(x)`` as a list of scalars for a tuple of input scalars (the controller's form)."""
        y = self(jnp.stack(x))
        return [y[n] for n in range(self.n_out)]

    @classmethod
    def networks(cls, rbf, mlp, dtype) -> dict[str, AbstractBasis]:
        """Each network's MLP, its weights read from ``mlp.weights`` (:func:`net_slices`)."""
        if mlp is None:
            raise ValueError("controller.rbf.basis = 'mlp' needs a [controller.mlp] table")
        where = net_slices(RBF_INPUTS, mlp.hidden, mlp.nodes)
        return {net: mlp_basis(mlp, n_in, where[net][0], dtype) for net, n_in in RBF_INPUTS.items()}


def layout(inputs: int, hidden: tuple[int, ...], nodes: int) -> list[tuple[int, int]]:
    """The (out, in) shape of each layer of one network: the hidden layers, then the output."""
    widths = (inputs, *hidden, nodes)
    return [(widths[i + 1], widths[i]) for i in range(len(widths) - 1)]


def _net_size(inputs, hidden, nodes) -> int:
    return sum(o * i + o for o, i in layout(inputs, hidden, nodes))


def net_slices(nets: dict[str, int], hidden, nodes) -> dict[str, tuple[int, int]]:
    """``net -> (start, stop)`` of each network's weights in the flat leaf."""
    out, lo = {}, 0
    for net, n_in in nets.items():
        hi = lo + _net_size(n_in, tuple(hidden), nodes)
        out[net], lo = (lo, hi), hi
    return out


def n_weights(nets: dict[str, int], hidden, nodes) -> int:
    """The length P of the flat weights of the networks ``nets`` (name -> inputs)."""
    return sum(_net_size(n_in, tuple(hidden), nodes) for n_in in nets.values())


def init_weights(nets: dict[str, int], hidden, nodes, seed: int = 0, scale: float = 1.0):
    """The default flat weights (P,) float64: per network ``net`` (its own stream of
    ``numpy.random.default_rng([seed, net's index])``), each ``W`` LeCun normal
    (``N(0, scale^2 / fan_in)``), each ``b`` zero."""
    parts = []
    for k, n_in in enumerate(nets.values()):
        rng = np.random.default_rng([int(seed), k])
        for o, i in layout(n_in, tuple(hidden), nodes):
            parts.append((scale / np.sqrt(i)) * rng.standard_normal(o * i))
            parts.append(np.zeros(o))
    return np.concatenate(parts)


def mlp_basis(params: MLPParams, n_in: int, offset: int, dtype) -> MLPBasis:
    """The MLP of one network with ``n_in`` inputs, its weights read from
    ``params.weights[offset:]`` in the order of :func:`layout`."""
    w = jnp.asarray(params.weights, dtype)
    layers, i = [], offset
    shapes = layout(n_in, tuple(params.hidden), int(params.nodes))
    for j, (o, n) in enumerate(shapes):
        W = w[i : i + o * n].reshape(o, n)
        b = w[i + o * n : i + o * n + o]
        i += o * n + o
        fn = params.activation if j < len(shapes) - 1 else "bounded_" + params.output
        layers.append(Dense(W, b, fn))
    return MLPBasis(tuple(layers), n_in, int(params.nodes))


def _default_weights(v: dict):
    return init_weights(RBF_INPUTS, v["hidden"], v["nodes"], v["seed"], v["init_scale"])


class MLPParams(eqx.Module):
    """``[controller.mlp]`` (read where ``controller.rbf.basis = "mlp"``): the structure
    (``hidden`` widths, ``nodes`` outputs per network, the hidden ``activation`` and the bounded
    ``output``), the initialisation (``seed``, ``init_scale``) and the flat ``weights`` (P,) of
    the three networks (:func:`layout`), a leaf the tuner and sweeps see as any other."""

    hidden: tuple = structure(
        "ints", (16, 16), doc="the hidden layers' widths (the same for every network)", lo=1
    )
    nodes: int = structure(
        "int", 7, lo=1, doc="the features per network: the outputs adapted online"
    )
    activation: str = choice(ACTIVATIONS, "tanh", doc="the hidden layers' activation")
    output: str = choice(
        OUTPUTS, "sigmoid", doc="the bounded output layer: sigmoid, features in (0, 1); tanh, "
        "in (-1, 1)"
    )  # fmt: skip
    seed: int = structure("int", 0, lo=0, doc="the seed of the default weights")
    init_scale: float = structure(
        "float", 1.0, doc="the default weights' scale (times LeCun's 1/sqrt(fan_in))", **POS
    )
    weights: Float[Array, " P"] = param(
        "weights",
        default=Derived("drawn from seed (LeCun normal times init_scale, zero biases)",
                        _default_weights),
        doc="the three networks' weights, flat (M, C, G; per layer W row-major, then b)",
        tunable="weights",
        tune_doc="the learned basis's weights as they are ({name}: mlp, every network's; M, C "
        "or G, one network's)",
    )  # fmt: skip
