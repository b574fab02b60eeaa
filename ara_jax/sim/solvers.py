"""Lean fixed-step explicit solvers, as diffrax solvers, and compensated accumulation.

diffrax's stock ``Heun`` is an adaptive Runge-Kutta pair: in constant-step mode it still computes
its embedded error estimate, which costs about 2.5x (measured in the brief). These solvers compute
their stages and nothing else, return no error estimate, and so can only run with a constant step.
They plug into ``diffrax.diffeqsolve`` like any other solver and drive ara-jax's own fixed-step
loop (:mod:`ara_jax.sim.simulate`) through the same ``increment`` method.

Precision. A fixed-step solver adds a small increment ``dy = h sum_i b_i k_i`` to the state at
every step. In float32 each addition rounds to the state's own precision (7 digits): over 1e5
steps the rounding errors of the additions, not the arithmetic of the vector field, dominate
(docs/precision.md). :class:`Compensated` wraps a lean solver and carries, per state, the low-order
part that rounding dropped (Knuth's error-free two-sum, ``hi + lo = y`` to about 14 digits), so the
state accumulates as if in double precision while every stage is evaluated in float32. The
compensation lives in diffrax's ``solver_state``, so it works through ``diffeqsolve`` unchanged,
and it is differentiable: its derivative is that of the plain sum.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
from diffrax import AbstractTerm, LocalLinearInterpolation

from ..model import floating_scalar as fs

__all__ = [
    "AbstractLeanSolver",
    "LeanEuler",
    "LeanHeun",
    "LeanRK4",
    "Compensated",
    "two_sum_add",
    "compensated_add",
    "FIXED_STEP",
    "ADAPTIVE",
    "ManifoldRK",
    "MANIFOLD",
    "manifold_of",
]


def _axpy(y, *pairs):
    """``y + sum_i a_i * k_i`` over PyTrees, ``pairs = ((a_i, k_i), ...)``."""

    def f(y_leaf, *k_leaves):
        out = y_leaf
        for (a, _), k in zip(pairs, k_leaves):
            out = out + a * k
        return out

    return jtu.tree_map(f, y, *[k for _, k in pairs])


def _combination(*pairs):
    """``sum_i a_i * k_i`` over PyTrees (the increment of a step, before it meets the state)."""

    def f(*k_leaves):
        out = pairs[0][0] * k_leaves[0]
        for (a, _), k in zip(pairs[1:], k_leaves[1:]):
            out = out + a * k
        return out

    return jtu.tree_map(f, *[k for _, k in pairs])


@jax.custom_jvp
def two_sum_add(hi, lo, dy):
    """``(hi', lo')`` with ``hi' + lo' = hi + lo + dy``, ``hi'`` the rounded sum (arrays, scalars).

    ``b = dy + lo`` is rounded once (an error relative to the increment, not to the state); the
    rounding error of ``hi + b`` is recovered by Dekker's fast two-sum ``b - ((hi + b) - hi)``,
    exact whenever ``|hi| >= |b|``, i.e. whenever the increment is smaller than the state. Where
    it is not (a state passing through zero), the error left is below one rounding of ``b``
    itself, as small as that of ``dy``. Three additions per state, half of Knuth's branch-free
    two-sum, whose exactness in that case buys nothing here. Requires IEEE arithmetic without
    reassociation (XLA's default; a fast-math build would fold ``lo'`` to zero: a test checks).
    """
    b = dy + lo
    s = hi + b
    return s, b - (s - hi)


@two_sum_add.defjvp
def _two_sum_add_jvp(primals, tangents):
    # The derivative of the exact sum: everything moves hi, the rounding residue has none. Linear
    # in the tangents, so reverse mode (the discrete adjoint's vjp of a step) transposes it.
    hi, lo, dy = primals
    dhi, dlo, ddy = tangents
    out = two_sum_add(hi, lo, dy)
    return out, (dhi + dlo + ddy, jnp.zeros_like(out[1]))


class AbstractLeanSolver(diffrax.AbstractSolver):
    """A fixed-step explicit solver that exposes its increment ``y1 - y0`` (see ``increment``).

    ``dt`` (s, optional, static): the constant step. Given, every step uses it as ``h`` instead
    of ``t1 - t0``: in float32 at t = 10 s the difference of two times is quantised to the time's
    own spacing (1e-6 s), a 1% error in a 1e-4 s step that shifted 1e5-step trajectories by 3e-4
    rad (docs/precision.md). It must be the step the times advance by (``dt0`` of
    ``diffeqsolve`` with a constant step size).
    """

    dt: float | None = eqx.field(default=None, static=True)
    term_structure: ClassVar = AbstractTerm
    interpolation_cls: ClassVar[Callable[..., LocalLinearInterpolation]] = LocalLinearInterpolation

    def _h(self, t0, t1):
        if self.dt is None:
            return t1 - t0
        return jnp.asarray(self.dt, jnp.result_type(t0))

    def init(self, terms, t0, t1, y0, args):
        return None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def increment(self, terms, t0, t1, y0, args):
        """``y1 - y0`` of one step from ``y0`` at ``t0`` to ``t1``, not yet added to ``y0``."""
        raise NotImplementedError

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        dy = self.increment(terms, t0, t1, y0, args)
        y1 = jtu.tree_map(jnp.add, y0, dy)
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful


class LeanEuler(AbstractLeanSolver):
    """Explicit Euler, order 1, one stage."""

    def order(self, terms):
        return 1

    def increment(self, terms, t0, t1, y0, args):
        h = self._h(t0, t1)
        return _combination((h, terms.vf(t0, y0, args)))


class LeanHeun(AbstractLeanSolver):
    """Heun's method (explicit trapezoid), order 2, two stages, no error estimate."""

    def order(self, terms):
        return 2

    def increment(self, terms, t0, t1, y0, args):
        h = self._h(t0, t1)
        k1 = terms.vf(t0, y0, args)
        k2 = terms.vf(t1, _axpy(y0, (h, k1)), args)
        return _combination((0.5 * h, k1), (0.5 * h, k2))


class LeanRK4(AbstractLeanSolver):
    """The classical Runge-Kutta method, order 4, four stages, no error estimate."""

    def order(self, terms):
        return 4

    def increment(self, terms, t0, t1, y0, args):
        h = self._h(t0, t1)
        tm = t0 + 0.5 * h
        k1 = terms.vf(t0, y0, args)
        k2 = terms.vf(tm, _axpy(y0, (0.5 * h, k1)), args)
        k3 = terms.vf(tm, _axpy(y0, (0.5 * h, k2)), args)
        k4 = terms.vf(t1, _axpy(y0, (h, k3)), args)
        return _combination((h / 6.0, k1), (h / 3.0, k2), (h / 3.0, k3), (h / 6.0, k4))


class Compensated(diffrax.AbstractSolver):
    """A lean solver whose state accumulates without rounding drift (compensated summation).

    The stages see the rounded state ``hi``; the increment is added to ``(hi, lo)`` by
    :func:`two_sum_add`, ``lo`` kept in ``solver_state``. Same order as the wrapped solver; the
    state returned (and saved by ``diffeqsolve``) is ``hi``, correct to the state's own precision
    at every step instead of drifting by one rounding per step.
    """

    solver: AbstractLeanSolver
    term_structure: ClassVar = AbstractTerm
    interpolation_cls: ClassVar[Callable[..., LocalLinearInterpolation]] = LocalLinearInterpolation

    def order(self, terms):
        return self.solver.order(terms)

    def init(self, terms, t0, t1, y0, args):
        return jtu.tree_map(jnp.zeros_like, y0)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        dy = self.solver.increment(terms, t0, t1, y0, args)
        y1, lo = compensated_add(y0, solver_state, dy)
        return y1, None, dict(y0=y0, y1=y1), lo, diffrax.RESULTS.successful


def compensated_add(y, lo, dy):
    """:func:`two_sum_add` leaf by leaf over PyTrees of one structure: ``(y', lo')``."""
    leaves, treedef = jtu.tree_flatten(y)
    pairs = [
        two_sum_add(a, b, c)
        for a, b, c in zip(leaves, treedef.flatten_up_to(lo), treedef.flatten_up_to(dy))
    ]
    return (
        jtu.tree_unflatten(treedef, [p[0] for p in pairs]),
        jtu.tree_unflatten(treedef, [p[1] for p in pairs]),
    )


FIXED_STEP = {"euler": LeanEuler, "heun": LeanHeun, "rk4": LeanRK4}
ADAPTIVE = {"tsit5": diffrax.Tsit5, "dopri5": diffrax.Dopri5, "dopri8": diffrax.Dopri8}


class ManifoldRK(eqx.Module):
    """An explicit Runge-Kutta-Munthe-Kaas step of the whole robot's state on scalars
    (docs/free_flight.md §7): the body's attitude on its Lie group, a unit quaternion advanced
    by the exponential of an increment in the algebra (each stage's slope through ``dexp^-1``),
    every other state (position, velocities, joints, the auxiliaries: rotor lags, controller
    states) in its vector space; the tableau's stages run as one loop
    (:func:`~ara_jax.model.floating_scalar.rkmk_increments`). On a vector space it is the
    classical method of the same ``name`` (:data:`FIXED_STEP`), of the same ``order``.

    :meth:`step` adds the increments plainly; :meth:`compensated_step` adds every vector
    state's by two-sum, carrying the low parts that rounding dropped (``sim.precision =
    "compensated"``, as :class:`Compensated` does on the prescribed base); the attitude is
    composed with a rotation and renormalised at every step, so it carries none."""

    name: str = eqx.field(static=True)
    tableau: tuple = eqx.field(static=True)
    order: int = eqx.field(static=True)

    def step(self, field, x0, aux0: tuple, h):
        """``(x1, aux1)``: one step of ``h`` from ``(x0, aux0)`` (a
        :class:`~ara_jax.model.floating_scalar.ScalarState` and a tuple of scalars) under
        ``field(x, aux, c) -> ((dv, dw, ddq), daux)``."""
        return fs.rkmk_apply(x0, aux0, fs.rkmk_increments(field, x0, aux0, h, self.tableau))

    def compensated_step(self, field, x0, aux0: tuple, h, lo):
        """``(x1, aux1, lo1)``: the same step with the vector states accumulated by two-sum;
        ``lo = (lo_x, lo_aux)``, ``lo_x`` the low parts of ``(p, v, w, q, dq)`` (each a tuple of
        scalars) and ``lo_aux`` of the auxiliaries (start both at zero: :meth:`zero_lo`)."""
        (dp, dth, dqq), (dv, dw, ddq), dz = fs.rkmk_increments(field, x0, aux0, h, self.tableau)
        lo_x, lo_aux = lo
        vec, lo_x = compensated_add(
            (x0.p, x0.v, x0.w, x0.q, x0.dq), lo_x, (dp, dv, dw, dqq, ddq)
        )  # fmt: skip
        aux1, lo_aux = compensated_add(aux0, lo_aux, dz)
        p, v, w, q, dq = vec
        x1 = fs.ScalarState(p=p, quat=fs.quat_integrate(x0.quat, dth), v=v, w=w, q=q, dq=dq)
        return x1, aux1, (lo_x, lo_aux)

    @staticmethod
    def zero_lo(x0, aux0: tuple):
        """The low parts of a compensated run's start: zeros of the vector states' structure
        (made from the state itself, so that they are batched as it is)."""
        zero = lambda a: a - a  # noqa: E731 - a 0 of the state's dtype and batching
        vec = (x0.p, x0.v, x0.w, x0.q, x0.dq)
        return jtu.tree_map(zero, vec), jtu.tree_map(zero, aux0)


#: The whole robot's steps by ``sim.solver`` name: the manifold methods of the fixed-step solvers.
MANIFOLD = {
    "euler": ManifoldRK("euler", fs.EULER_TABLEAU, 1),
    "heun": ManifoldRK("heun", fs.HEUN_TABLEAU, 2),
    "rk4": ManifoldRK("rk4", fs.RK4_TABLEAU, 4),
}


def manifold_of(solver) -> ManifoldRK:
    """The whole robot's step for a ``sim.solver`` (a fixed-step solver's name or class)."""
    if not isinstance(solver, str):
        solver = next((k for k, cls in FIXED_STEP.items() if cls is solver), solver)
    try:
        return MANIFOLD[solver]
    except (KeyError, TypeError):
        raise ValueError(
            f"sim.solver: the whole robot runs a manifold Runge-Kutta step; expected one of "
            f"{sorted(MANIFOLD)}, got {solver!r}"
        ) from None
