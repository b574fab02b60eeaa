"""The feasible envelope: where following the reference stays within the hardware's limits.

A scenario is *feasible* when what its reference demands is within the limits: each joint's
peak torque (the plant's inverse dynamics along the reference plus the joints' friction,
:func:`~ara_jax.sim.reference_peak_torque`) within ``actuator.tau_max`` and, on a free base,
each rotor's peak thrust holding the body (:func:`~ara_jax.sim.free_flight.reference_peaks`,
the body level, scaled by :func:`wind_factor` for the body leaning into the wind) within
``rotors.thrust_max``. Past it no controller follows the reference, so a comparison of
gains there says nothing about the gains. :func:`feasible_grid` maps it over a grid of axes as
one batched program; :func:`compare` summarises tuned against baseline errors over its feasible
part (docs/tuning.md, "Where tuned gains hold").
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._x64 import ensure_x64
from ..sim.loops import loop_of, wind_factor
from ..sim.params import ScenarioParams, apply_axes
from ..sim.simulate import SimSettings

__all__ = ["Feasibility", "feasible_grid", "compare", "wind_factor", "RATIO_STATS"]

#: The statistics :func:`compare` reports of the tuned-to-baseline error ratio.
RATIO_STATS = ("median", "p95", "worst", "worse_fraction")


class Feasibility(NamedTuple):
    """The demand against the limits at each scenario of a grid: ``values`` (N, n_axes) the
    axes' values, ``demand`` (N, m) and ``limit`` (N, m) the peaks and their limits (``names``:
    ``tau_1``, ``tau_2`` in N m, then ``thrust_1``... in N on a free base; an absent limit is
    +inf)."""

    values: np.ndarray
    demand: np.ndarray
    limit: np.ndarray
    names: tuple[str, ...]

    @property
    def feasible(self) -> np.ndarray:
        """(N,) bool: every demand within its limit."""
        return np.all(self.demand <= self.limit, axis=1)

    @property
    def margin(self) -> np.ndarray:
        """(N,) the smallest relative margin ``1 - demand / limit`` over the limits (> 0
        feasible, < 0 past a limit; +inf where nothing is limited)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            m = np.where(np.isfinite(self.limit), 1.0 - self.demand / self.limit, np.inf)
        return np.min(m, axis=1)


def _demand(tree: ScenarioParams, settings: SimSettings, dtype):
    """One scenario's ``(demand (m,), limit (m,))`` (see :class:`Feasibility`)."""
    return loop_of(tree).demand(tree, settings, dtype)


def feasible_grid(
    base: ScenarioParams, axes, values: np.ndarray, settings: SimSettings, dtype=jnp.float64
) -> Feasibility:
    """The demand and the limits at each row of ``values`` (N, n_axes): scenario ``i`` is
    ``base`` with axis ``a``'s accessors (``axes``, as a sweep's) set to ``values[i, a]``. One
    vmapped program over the rows, in ``dtype`` (float64 by default: a feasibility boundary is
    a comparison, and rounding should not move it; JAX's 64-bit mode is turned on for it, as a
    float64 run does)."""
    if np.dtype(dtype) == np.float64:
        ensure_x64()
    values = np.asarray(values, float).reshape(len(values), -1)
    fn = jax.jit(jax.vmap(lambda row: _demand(apply_axes(base, axes, row), settings, dtype)))
    demand, limit = (np.asarray(x, float) for x in fn(jnp.asarray(values, dtype)))
    k = demand.shape[1]
    n_tau = 2
    names = tuple(f"tau_{j + 1}" for j in range(n_tau)) + tuple(
        f"thrust_{j + 1}" for j in range(k - n_tau)
    )
    return Feasibility(values, demand, limit, names)


def compare(tuned: np.ndarray, baseline: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """The tuned-to-baseline ratio of an error over scenarios: ``tuned`` and ``baseline`` (N,)
    or (N, J) (a value per joint), ``mask`` (N,) the scenarios counted (the feasible ones that
    neither run diverged on). Returns per column ``median``, ``p95`` and ``worst`` of the ratio
    and ``worse_fraction``, the share of counted scenarios where tuned is worse (ratio > 1);
    lists of J values for 2-D input, floats for 1-D; None where nothing is counted."""
    t, b = np.asarray(tuned, float), np.asarray(baseline, float)
    flat = t.ndim == 1
    t, b = t.reshape(len(t), -1), b.reshape(len(b), -1)
    mask = np.ones(len(t), bool) if mask is None else np.asarray(mask, bool)
    if not mask.any():
        return dict.fromkeys(RATIO_STATS)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = t[mask] / b[mask]
    out = {
        "median": np.median(r, axis=0),
        "p95": np.percentile(r, 95, axis=0),
        "worst": np.max(r, axis=0),
        "worse_fraction": np.mean(r > 1.0, axis=0),
    }
    return {k: float(v[0]) if flat else [float(x) for x in v] for k, v in out.items()}
