"""What the tuner optimises: parameters of the scenario tree, each through a transform.

A tuned parameter maps an unconstrained array ``theta`` (what the optimiser moves) onto leaves of
a :class:`~ara_jax.sim.params.ScenarioParams` through accessors: positive gains through their
logarithm, centres freely or as increasing steps. The configuration layer compiles each name of
``tune.params`` into one of these (``ara_jax.config.tune``); the tuner calls :meth:`init` on the
training set's base tree and :meth:`apply` inside its loss, one scenario at a time.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..sim.params import Accessor, ScenarioParams

__all__ = [
    "AbstractParam",
    "LogParam",
    "SharedLogParam",
    "LogScaleParam",
    "CentresParam",
    "WeightsParam",
    "apply_params",
]


class AbstractParam(eqx.Module):
    """One tuned parameter: ``name`` labels its entry of ``theta`` (and of histories and
    checkpoints); :meth:`init` is its starting value, :meth:`apply` writes it into a tree."""

    name: eqx.AbstractVar[str]

    @abc.abstractmethod
    def init(self, tree: ScenarioParams) -> np.ndarray:
        """The unconstrained value (float64) that reproduces ``tree``'s own values."""

    @abc.abstractmethod
    def apply(self, theta, tree: ScenarioParams) -> ScenarioParams:
        """``tree`` with this parameter's leaves set from ``theta`` (traceable)."""


class LogParam(AbstractParam):
    """A positive leaf through its logarithm, element by element; with ``mean`` one scalar for
    the whole leaf (its log-mean at the start)."""

    name: str = eqx.field(static=True)
    accessor: Accessor = eqx.field(static=True)
    mean: bool = eqx.field(static=True, default=False)

    def init(self, tree):
        x = np.asarray(self.accessor.get(tree), float)
        return np.log(np.mean(x)) if self.mean else np.log(x)

    def apply(self, theta, tree):
        return self.accessor.set(tree, jnp.exp(theta))


class SharedLogParam(AbstractParam):
    """One log-value shared by several leaves (every network's widths): starts at the log of the
    mean of their means."""

    name: str = eqx.field(static=True)
    accessors: tuple[Accessor, ...] = eqx.field(static=True)

    def init(self, tree):
        return np.log(np.mean([np.mean(np.asarray(a.get(tree), float)) for a in self.accessors]))

    def apply(self, theta, tree):
        for a in self.accessors:
            tree = a.set(tree, jnp.exp(theta))
        return tree


class LogScaleParam(AbstractParam):
    """One log-factor multiplying several leaves as each scenario has them (every centre): starts
    at 0, so that the scenario set's own values are where it begins."""

    name: str = eqx.field(static=True)
    accessors: tuple[Accessor, ...] = eqx.field(static=True)

    def init(self, tree):
        return np.asarray(0.0)

    def apply(self, theta, tree):
        for a in self.accessors:
            tree = a.set(tree, jnp.exp(theta) * a.get(tree))
        return tree


class CentresParam(AbstractParam):
    """A centres leaf (inputs, nodes): free, or ``ordered`` (the first centre, then the log of
    each gap, so that the centres stay increasing along the nodes)."""

    name: str = eqx.field(static=True)
    accessor: Accessor = eqx.field(static=True)
    ordered: bool = eqx.field(static=True, default=False)

    def init(self, tree):
        c = np.asarray(self.accessor.get(tree), float)
        if not self.ordered:
            return c
        return np.concatenate([c[:, :1], np.log(np.diff(c, axis=1))], axis=1)

    def apply(self, theta, tree):
        if self.ordered:
            theta = jnp.concatenate(
                [theta[:, :1], theta[:, :1] + jnp.cumsum(jnp.exp(theta[:, 1:]), axis=1)], axis=1
            )
        return self.accessor.set(tree, theta)


class WeightsParam(AbstractParam):
    """A flat weights leaf (a learned basis's), or its elements ``[start, stop)`` (one
    network's), as they are: unconstrained, so ``theta`` is the weights themselves."""

    name: str = eqx.field(static=True)
    accessor: Accessor = eqx.field(static=True)
    start: int = eqx.field(static=True, default=0)
    stop: int | None = eqx.field(static=True, default=None)

    def init(self, tree):
        return np.asarray(self.accessor.get(tree), float)[self.start : self.stop]

    def apply(self, theta, tree):
        old = jnp.asarray(self.accessor.get(tree))
        return self.accessor.set(tree, old.at[self.start : self.stop].set(theta))


def apply_params(params: tuple[AbstractParam, ...], theta: dict, tree: ScenarioParams):
    """``tree`` with every parameter of ``params`` set from its entry of ``theta``."""
    for p in params:
        tree = p.apply(theta[p.name], tree)
    return tree
