"""Lean fixed-step explicit solvers, as diffrax solvers.

diffrax's stock ``Heun`` is an adaptive Runge-Kutta pair: in constant-step mode it still computes
its embedded error estimate, which costs about 2.5x (measured in the brief). These solvers compute
their stages and nothing else, return no error estimate, and so can only run with a constant step.
They plug into ``diffrax.diffeqsolve`` like any other solver and drive ara-jax's own fixed-step
loop (:mod:`ara_jax.simulation.simulate`) through the same ``step`` method.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import diffrax
import jax.tree_util as jtu
from diffrax import AbstractTerm, LocalLinearInterpolation

__all__ = ["LeanEuler", "LeanHeun", "LeanRK4", "SOLVERS", "FIXED_STEP", "ADAPTIVE"]


def _axpy(y, *pairs):
    """``y + sum_i a_i * k_i`` over PyTrees, ``pairs = ((a_i, k_i), ...)``."""

    def f(y_leaf, *k_leaves):
        out = y_leaf
        for (a, _), k in zip(pairs, k_leaves):
            out = out + a * k
        return out

    return jtu.tree_map(f, y, *[k for _, k in pairs])


class _LeanSolver(diffrax.AbstractSolver):
    term_structure: ClassVar = AbstractTerm
    interpolation_cls: ClassVar[Callable[..., LocalLinearInterpolation]] = LocalLinearInterpolation

    def init(self, terms, t0, t1, y0, args):
        return None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


class LeanEuler(_LeanSolver):
    """Explicit Euler, order 1, one stage."""

    def order(self, terms):
        return 1

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        h = t1 - t0
        k1 = terms.vf(t0, y0, args)
        y1 = _axpy(y0, (h, k1))
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful


class LeanHeun(_LeanSolver):
    """Heun's method (explicit trapezoid), order 2, two stages, no error estimate."""

    def order(self, terms):
        return 2

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        h = t1 - t0
        k1 = terms.vf(t0, y0, args)
        k2 = terms.vf(t1, _axpy(y0, (h, k1)), args)
        y1 = _axpy(y0, (0.5 * h, k1), (0.5 * h, k2))
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful


class LeanRK4(_LeanSolver):
    """The classical Runge-Kutta method, order 4, four stages, no error estimate."""

    def order(self, terms):
        return 4

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        h = t1 - t0
        tm = t0 + 0.5 * h
        k1 = terms.vf(t0, y0, args)
        k2 = terms.vf(tm, _axpy(y0, (0.5 * h, k1)), args)
        k3 = terms.vf(tm, _axpy(y0, (0.5 * h, k2)), args)
        k4 = terms.vf(t1, _axpy(y0, (h, k3)), args)
        y1 = _axpy(y0, (h / 6.0, k1), (h / 3.0, k2), (h / 3.0, k3), (h / 6.0, k4))
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful


FIXED_STEP = {"euler": LeanEuler, "heun": LeanHeun, "rk4": LeanRK4}
ADAPTIVE = {"tsit5": diffrax.Tsit5, "dopri5": diffrax.Dopri5, "dopri8": diffrax.Dopri8}
SOLVERS = {**FIXED_STEP, **ADAPTIVE}
