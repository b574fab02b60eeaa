"""How a batch of runs is differentiated: the strategies of :func:`simulate_batch` for reverse
mode through the fixed-step loop (as diffrax passes ``adjoint=...`` objects). The values are the
same whichever is used; the memory and the time are not (docs/tuning.md)."""

from __future__ import annotations

import abc

import equinox as eqx
import jax

from .adjoint import block_length, fixed_step_loop
from .closed_loop import FlatLayout, Scenario
from .settings import SimSettings
from .simulate import Metrics, _finish, _loop_start, _make_step, simulate_trajectory

__all__ = [
    "AbstractAdjoint",
    "CheckpointAdjoint",
    "DiscreteAdjoint",
    "ADJOINTS",
    "simulate_batch",
]


class AbstractAdjoint(eqx.Module):
    """How reverse-mode gradients go through the fixed-step loop of :func:`simulate_batch`
    (values are the same whichever is used), as diffrax passes ``adjoint=...`` objects."""

    @abc.abstractmethod
    def batch_metrics(self, scenarios: Scenario, settings: SimSettings) -> Metrics:
        """Metrics of a batch (every leaf of ``scenarios`` with a leading axis B)."""


class CheckpointAdjoint(AbstractAdjoint):
    """``vmap`` of :func:`simulate_trajectory`: JAX's transpose of the loop, one state kept per
    save interval; forward mode (``jax.jvp``) works too. Also used for adaptive solvers."""

    def batch_metrics(self, scenarios, settings):
        return jax.vmap(lambda s: simulate_trajectory(s, settings, False).metrics)(scenarios)


class DiscreteAdjoint(AbstractAdjoint):
    """The discrete adjoint of :mod:`ara_jax.sim.adjoint`, run on the whole batch at once
    (the step is ``vmap`` of the one-trajectory step): about ``2 sqrt(steps)`` states of memory;
    reverse mode only. The tuner's reverse-mode gradients use it. An adaptive solver falls back
    to :class:`CheckpointAdjoint`."""

    def batch_metrics(self, scenarios, settings):
        if not settings.fixed_step:
            return CheckpointAdjoint().batch_metrics(scenarios, settings)
        carry0, prepared = jax.vmap(lambda s: _loop_start(s, settings))(scenarios)
        y0 = carry0[0]
        step = _make_step(settings, FlatLayout.of(y0, scenarios), y0[0].dtype)
        step_b = jax.vmap(step, in_axes=(None, 0, 0))
        n = settings.n_steps
        carryT = fixed_step_loop(step_b, carry0, prepared, n, block_length(n))
        return jax.vmap(lambda s, c: _finish(settings, s, c))(scenarios, carryT)


#: The spellings ``simulate_batch`` also takes for its strategies (names kept from version 0.1).
ADJOINTS = {"checkpoint": CheckpointAdjoint, "discrete": DiscreteAdjoint}


def simulate_batch(
    scenarios: Scenario,
    settings: SimSettings,
    adjoint: AbstractAdjoint | str | None = None,
) -> Metrics:
    """Metrics of a batch of scenarios: every leaf of ``scenarios`` has a leading axis B.

    ``adjoint``: an :class:`AbstractAdjoint` (:class:`CheckpointAdjoint`, the default, or
    :class:`DiscreteAdjoint`), or its name in :data:`ADJOINTS`.
    """
    if adjoint is None:
        adjoint = CheckpointAdjoint()
    if isinstance(adjoint, str):
        if adjoint not in ADJOINTS:
            raise ValueError(f"adjoint: expected one of {tuple(ADJOINTS)}, got {adjoint!r}")
        adjoint = ADJOINTS[adjoint]()
    if not isinstance(adjoint, AbstractAdjoint):
        raise TypeError(f"adjoint: expected an AbstractAdjoint, got {type(adjoint).__name__}")
    return adjoint.batch_metrics(scenarios, settings)
