"""How the tuner differentiates its loss: forward mode for few parameters, reverse mode
through the loop's adjoint beyond (:class:`AbstractGradient` and its strategies, chosen by the
measured crossovers)."""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ..sim.adjoints import AbstractAdjoint, DiscreteAdjoint

__all__ = [
    "forward_value_and_grad",
    "gradient_mode",
    "AbstractGradient",
    "AutoGradient",
    "ForwardGradient",
    "ReverseGradient",
    "GRADIENT_MODES",
]


# Measured crossovers (experiments/gradient_cost.py, 2-core CPU, docs/tuning.md): forward mode
# costs about 1 + 0.75 k forward passes for k parameters on 16 scenarios and 1 + 1.9 k on 256;
# the discrete adjoint 11x and 5.3x whatever k. So forward mode up to 12 parameters on small
# training sets, up to 2 on large ones.
def forward_value_and_grad(loss):
    """``(value, gradient)`` of ``loss(theta, numeric)`` by forward mode: one tangent per scalar
    parameter, batched, with the primal computed once. Cheaper than reverse mode for few
    parameters on small batches (measured: 4.7x against 11x a forward pass for 5 parameters,
    docs/tuning.md)."""

    def vg(theta, numeric):
        val, jac, unravel = _tangents(lambda th: loss(th, numeric), theta)
        return val, unravel(jac)

    return vg


def _tangents(f, theta):
    """``(f(theta), the tangents (P, ...) of f along each scalar of theta, theta's unravel)``:
    forward mode, one batched ``jax.jvp`` with the primal computed once."""
    flat, unravel = ravel_pytree(theta)
    g = lambda x: f(unravel(x))  # noqa: E731
    basis = jnp.eye(flat.size, dtype=flat.dtype)
    val, jac = jax.vmap(lambda v: jax.jvp(g, (flat,), (v,)), out_axes=(None, 0))(basis)
    return val, jac, unravel


FORWARD_MAX_PARAMS = {"small": 12, "large": 2}
SMALL_BATCH = 64


class AbstractGradient(eqx.Module):
    """How the tuner differentiates its loss, as diffrax passes ``adjoint=...``:
    :meth:`scenario_value_and_grad` makes ``(theta, batch) -> (losses, gradients)`` of every
    scenario of a batch for a problem;
    :meth:`resolve` is the concrete way for a problem run ``n_stacked`` at a time (itself, but
    for :class:`AutoGradient`); ``name`` is what the tuner's timing records."""

    name: ClassVar[str]

    @abc.abstractmethod
    def scenario_value_and_grad(self, problem):
        """``(theta, batch) -> (losses (B,), gradients)``, unjitted: every scenario's loss
        (``problem.losses_fn()``) and its gradient with respect to ``theta`` (each leaf with
        the batch axis in front, ``(B, ...)``); the tuner aggregates both over the whole batch
        (:func:`_compiled`)."""

    def resolve(self, problem, n_stacked: int = 1) -> AbstractGradient:
        return self


class ForwardGradient(AbstractGradient):
    """Forward mode, one tangent per scalar parameter (:func:`forward_value_and_grad`)."""

    name: ClassVar[str] = "forward"

    def scenario_value_and_grad(self, problem):
        losses = problem.losses_fn()

        def vg(theta, batch):
            val, jac, unravel = _tangents(lambda th: losses(th, batch), theta)
            return val, jax.vmap(unravel)(jac.T)  # (P, B) tangents -> a gradient a scenario

        return vg


class ReverseGradient(AbstractGradient):
    """Reverse mode through the loop's ``adjoint`` (:class:`DiscreteAdjoint` by default:
    memory ~ sqrt(steps))."""

    adjoint: AbstractAdjoint = eqx.field(default_factory=DiscreteAdjoint)
    name: ClassVar[str] = "reverse"

    def scenario_value_and_grad(self, problem):
        if not problem.loop.reverse_mode:
            raise ValueError(
                "ReverseGradient: a free base's loop has no adjoint here; differentiate it in "
                "forward mode (ForwardGradient or AutoGradient)"
            )
        losses = problem.losses_fn(self.adjoint, per_lane=True)

        def vg(theta, batch):
            b = jax.tree_util.tree_leaves(batch)[0].shape[0]
            lanes = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (b, *x.shape)), theta)
            L, pullback = jax.vjp(lambda t: losses(t, batch), lanes)
            (J,) = pullback(jnp.ones_like(L))  # scenario i's loss depends on lane i alone
            return L, J

        return vg


class AutoGradient(AbstractGradient):
    """Forward mode for few scalar parameters, else reverse mode, by the measured crossovers
    above and the number of scenarios evaluated together (the training set times the node
    counts batched)."""

    name: ClassVar[str] = "auto"

    def resolve(self, problem, n_stacked=1):
        if not problem.loop.reverse_mode:  # no adjoint of the loop: forward mode whatever the count
            return ForwardGradient()
        n = sum(int(np.size(v)) for v in problem.theta0.values())
        b = n_stacked * int(jax.tree_util.tree_leaves(problem.batches["train"])[0].shape[0])
        limit = FORWARD_MAX_PARAMS["small" if b <= SMALL_BATCH else "large"]
        return ForwardGradient() if n <= limit else ReverseGradient()

    def scenario_value_and_grad(self, problem):
        return self.resolve(problem).scenario_value_and_grad(problem)


#: ``tune.gradient``'s names for the strategies.
GRADIENT_MODES = {"auto": AutoGradient, "forward": ForwardGradient, "reverse": ReverseGradient}


def gradient_mode(problem, n_stacked: int = 1) -> str:
    """'forward' or 'reverse': how the problem's gradient is taken when ``n_stacked``
    problems like it run as one batch."""
    return problem.gradient.resolve(problem, n_stacked).name
