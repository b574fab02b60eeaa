"""The optimisers over K stacked problems, in optax's ``init``/``step`` shape: any optax
optimiser on the gradient (:class:`GradientMethod`) and evosax's CMA-ES (:class:`CMAESMethod`)."""

from __future__ import annotations

import abc
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._x64 import ensure_x64
from .pieces import _host, _lift

__all__ = [
    "Stack",
    "AbstractMethod",
    "GradientMethod",
    "CMAESMethod",
]


def _stack(trees):
    """The trees' leaves stacked on a new leading axis: NumPy's stack where every leaf is a
    NumPy array (the scenario sets, host arrays the tuner cuts into pieces: no program to
    compile), JAX's otherwise."""

    def stack(*x):
        return np.stack(x) if all(isinstance(a, np.ndarray) for a in x) else jnp.stack(x)

    return jax.tree_util.tree_map(stack, *trees)


def _strong_float64(x):
    """A floating array as float64 that is not weakly typed; anything else as it is."""
    if jnp.issubdtype(x.dtype, jnp.floating):
        return jax.lax.convert_element_type(x, jnp.float64)
    return x


def _broadcast(x, shape):
    """NumPy's broadcast of a NumPy array (no program to compile), JAX's of anything else."""
    return np.broadcast_to(x, shape) if isinstance(x, np.ndarray) else jnp.broadcast_to(x, shape)


def _default_params(es):
    """evosax's default parameters of ``es``, computed as one program: evosax builds them op by
    op, each operation a program for XLA to compile on a first run (41 for CMA-ES, 1.6 s of the
    demo's tuning alone on the 2-core machine; one program here, 0.2 s). The values and dtypes
    are evosax's; its Python floats come back as weakly typed float64 arrays, what a jitted
    ask or tell makes of them as arguments anyway."""
    return jax.jit(lambda: es.default_params)()


# --------------------------------------------------------------------------- the methods
class Stack(NamedTuple):
    """K problems of one structure as one batch, what a method works on: their compiled
    programs (``loss``, ``value_and_grad``, ``population``: each over a leading K axis), their
    starting parameters stacked (``theta0``, and ravelled: ``flat0`` (K, P)), and the ravel
    helpers between a problem's ``theta`` dict and its flat vector."""

    K: int
    loss: Any
    value_and_grad: Any
    population: Any
    theta0: Any
    flat0: Any
    unravel: Any
    ravel_k: Any
    unravel_k: Any


class AbstractMethod(eqx.Module):
    """An optimiser over K stacked problems, in optax's shape: :meth:`init` gives its state
    (with what it compiles once, ``aux``), :meth:`step` one step (or generation) from a state to
    the next; :meth:`save` and :meth:`load` put a state in a checkpoint's arrays and back."""

    uses_gradient: ClassVar[bool] = False

    @abc.abstractmethod
    def init(self, stack: Stack) -> tuple[Any, Any]:
        """``(aux, state)``: helpers built once, and the state at the start."""

    @abc.abstractmethod
    def step(self, aux, state, stack: Stack, train):
        """``(state, train_loss (K,), grad_norm (K,), candidate theta)`` after one step on the
        stacked training sets ``train``; the candidate is what the validation set judges."""

    def evaluation(self, aux, state, stack: Stack):
        """``(description, fn)``: what :meth:`step` evaluates on the training set, as a function
        of the batch alone at the start ``state``, in the shapes and dtypes a step gives it, so
        that compiling and timing it before the loop compiles the program the steps run and no
        other (:func:`~ara_jax.tune.loop.optimise`). By default the loss at ``theta0``."""
        return "the loss", lambda train: stack.loss(stack.theta0, train)

    def validation(self, aux, stack: Stack, candidate, val, train):
        """``(K,)``: the validation loss of the ``candidate`` :meth:`step` gave (``theta``,
        leaves ``(K, ...)``) on the stacked validation sets ``val``. By default the loss's
        program; ``train``, the training sets, for a method that evaluates it with the
        program its steps run."""
        return stack.loss(candidate, val)

    @abc.abstractmethod
    def save(self, state, stack: Stack) -> dict[str, np.ndarray]:
        """The state as named arrays (``flat``: the current parameters, (K, P))."""

    @abc.abstractmethod
    def load(self, aux, template, arrays: dict, stack: Stack):
        """The state :meth:`save` wrote, in the structure of ``template`` (an initial state)."""


class GradientMethod(AbstractMethod):
    """Any optax optimiser on the loss's gradient (the problem's :class:`AbstractGradient`);
    ``optimizer`` an ``optax.GradientTransformation``."""

    optimizer: Any = eqx.field(static=True)
    uses_gradient: ClassVar[bool] = True

    def init(self, stack):
        opt = self.optimizer
        opt_state = jax.vmap(opt.init)(stack.theta0)
        update = (
            jax.vmap(opt.update) if stack.K > 1 else _lift(opt.update, (0, 0, 0), 1, opt.update)
        )
        return update, (stack.theta0, opt_state)

    def step(self, update, state, stack, train):
        theta, opt_state = state
        loss, g = stack.value_and_grad(theta, train)
        sq = [jnp.sum(x**2, axis=tuple(range(1, x.ndim))) for x in jax.tree_util.tree_leaves(g)]
        gnorm = np.asarray(jnp.sqrt(sum(sq)), float)
        updates, opt_state = update(g, opt_state, theta)
        theta = jax.tree_util.tree_map(lambda a, b: a + b, theta, updates)
        return (theta, opt_state), loss, gnorm, theta

    def save(self, state, stack):
        theta, opt_state = state
        arrays = {
            f"s{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(opt_state))
        }
        arrays["flat"] = np.asarray(stack.ravel_k(theta))
        return arrays

    def load(self, aux, template, arrays, stack):
        leaves, treedef = jax.tree_util.tree_flatten(template[1])
        opt_state = jax.tree_util.tree_unflatten(
            treedef, [jnp.asarray(arrays[f"s{i}"]) for i in range(len(leaves))]
        )
        return stack.unravel_k(jnp.asarray(arrays["flat"])), opt_state


class CMAESMethod(AbstractMethod):
    """evosax's CMA-ES: ``population`` candidates a generation, evaluated as one batch, from a
    step ``sigma`` in the unconstrained parameters; ``seed`` one random stream for all K problems
    (each as if tuned alone). Needs evosax (``pip install 'ara-jax[es]'``)."""

    population: int = eqx.field(static=True, default=16)
    sigma: float = eqx.field(static=True, default=0.3)
    seed: int = eqx.field(static=True, default=0)

    def init(self, stack):
        from evosax.algorithms import CMA_ES

        # evosax makes its distribution's arrays in JAX's default float type: float64 here
        # whatever the process did before (the command turns 64-bit mode on at its start; a
        # script that had not sampled another population, step 1's losses 10% apart).
        ensure_x64()
        es = CMA_ES(population_size=self.population, solution=stack.flat0[0])
        es_params = _default_params(es).replace(std_init=self.sigma)
        key = jax.random.key(self.seed)
        key, k0 = jax.random.split(key)
        es_state = jax.vmap(es.init, in_axes=(None, 0, None))(k0, stack.flat0, es_params)
        # The state's floats in the types tell gives them (float64, not weak): the first
        # generation's ask and tell then run the programs the later ones do (compiled twice
        # each otherwise: the mean starts in the parameters' float32, the scalars weak). The
        # values are the same, and so is every generation, bit for bit.
        es_state = jax.tree_util.tree_map(_strong_float64, es_state)
        ask = _lift(es.ask, (None, 0, None), stack.K)
        tell = _lift(es.tell, (None, 0, 0, 0, None), stack.K)
        return (es_params, ask, tell, jax.vmap(stack.unravel_k)), (es_state, key)

    def _generation(self, aux, state):
        """``(key, tell's key, candidates (K, population, P), the state after ask)``: the
        generation :meth:`step` samples from ``state``."""
        es_params, ask = aux[0], aux[1]
        es_state, key = state
        key, ka, kt = jax.random.split(key, 3)
        pop, es_state = ask(ka, es_state, es_params)
        return key, kt, pop, es_state

    def step(self, aux, state, stack, train):
        es_params, _, tell, unravel_pop = aux
        key, kt, pop, es_state = self._generation(aux, state)
        fit = stack.population(unravel_pop(pop), train)  # (K, population)
        es_state, _ = tell(kt, pop, fit, es_state, es_params)
        loss = jnp.min(fit, axis=1)
        return (es_state, key), loss, np.full(stack.K, np.nan), stack.unravel_k(es_state.mean)

    def evaluation(self, aux, state, stack):
        """The population's losses, on the first generation :meth:`step` samples from
        ``state`` (its shapes and dtypes, so that the steps reuse the program)."""
        pop = aux[3](self._generation(aux, state)[2])  # aux[3]: unravel the population
        return (
            f"the population's losses ({self.population} candidates)",
            lambda train: stack.population(pop, train),
        )

    def validation(self, aux, stack, candidate, val, train):
        """The candidate (the distribution's mean) in every slot of a population, evaluated by
        the population's program on the validation sets cut as the training sets are: the
        program the steps compiled, not one more (the loss of a single candidate: 4-5 s of a
        cold demo's tuning on the 2-core machine, docs/development.md). Each slot's loss is the
        candidate's; the first is returned. Costs a population's lanes a validation
        scenario, a few tenths of a training step on small validation sets."""
        pop = jax.tree_util.tree_map(
            lambda x: _broadcast(_host(x)[:, None], (x.shape[0], self.population, *x.shape[1:])),
            candidate,
        )
        n_train = jax.tree_util.tree_leaves(train)[0].shape[1]
        return stack.population(pop, val, cut_as=n_train)[:, 0]

    def save(self, state, stack):
        es_state, key = state
        arrays = {f"s{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(es_state))}
        arrays["flat"] = np.asarray(es_state.mean)
        arrays["key"] = np.asarray(jax.random.key_data(key))
        return arrays

    def load(self, aux, template, arrays, stack):
        leaves, treedef = jax.tree_util.tree_flatten(template[0])
        es_state = jax.tree_util.tree_unflatten(
            treedef, [jnp.asarray(arrays[f"s{i}"]) for i in range(len(leaves))]
        )
        return es_state, jax.random.wrap_key_data(jnp.asarray(arrays["key"]))
