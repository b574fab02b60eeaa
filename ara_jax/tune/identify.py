"""System identification: the plant's parameters fitted to logged runs (docs/identify.md).

The logged torques drive the model open loop (what the actuator was commanded, held over each
log interval: a digital controller's zero-order hold), so a closed-loop log and an open-loop one
are fitted alike and the controller's own state never enters. A long log is cut into segments
(multiple shooting): each segment is simulated from its own initial state, a free variable of
the fit started at the logged state, so that an unstable or chattering loop does not make the
residual meaningless; the segments run batched with ``vmap``.

The fit is a weighted least-squares problem over ``y = (theta, X0)``: ``theta`` the named
leaves of the parameter tree (a positive one through its logarithm), ``X0`` (S, 4) each
segment's ``(q, dq)`` at its start. Its Jacobian is block-sparse (a segment's residual depends
on ``theta`` and its own start only); :func:`blocks` computes each segment's block with
forward mode, (P + 4) tangents, and the residual function handed to optimistix's
Levenberg-Marquardt carries them as its ``custom_jvp``, so that materialising the whole Jacobian
is a product, not P + 4 S passes through the simulator.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..sim.closed_loop import plant_acceleration
from ..sim.params import Accessor, ScenarioParams, build

__all__ = [
    "IdentParam",
    "Segments",
    "Identification",
    "Fit",
    "cut_segments",
    "blocks_at",
    "segment_angles",
    "solve",
    "covariance",
    "whiteness",
]


class IdentParam(eqx.Module):
    """One fitted scalar: ``name`` as results name it (``plant.m[1]``), the leaf (or element)
    it sets, and whether it is fitted through its logarithm (a positive quantity)."""

    name: str = eqx.field(static=True)
    accessor: Accessor = eqx.field(static=True)
    log: bool = eqx.field(static=True, default=True)

    def value(self, theta_i):
        return jnp.exp(theta_i) if self.log else theta_i

    def start(self, tree: ScenarioParams) -> float:
        x = float(np.asarray(self.accessor.get(tree), float))
        return math.log(x) if self.log else x


class Segments(eqx.Module):
    """A log cut into S segments of L samples on the fit's grid of spacing ``dt`` (s):
    ``t0`` (S,) s each segment's start, ``q`` (S, L, 2) rad the logged angles, ``tau``
    (S, L - 1, 2) N m the torque held over each interval, ``x0`` (S, 4) the logged state
    ``(q, dq)`` at each start (where the fit starts its initial states), ``mask`` (S, L) 1 where
    a sample was logged near the grid point (0 in a gap). ``substeps``: RK4 steps a log
    interval."""

    t0: Float[Array, " S"]
    q: Float[Array, "S L 2"]
    tau: Float[Array, "S Lm1 2"]
    x0: Float[Array, "S 4"]
    mask: Float[Array, "S L"]
    dt: float = eqx.field(static=True)
    substeps: int = eqx.field(static=True, default=1)

    @property
    def n(self) -> int:
        return self.q.shape[0]

    @property
    def length(self) -> int:
        return self.q.shape[1]


def cut_segments(t, q, dq, tau, mask, samples: int, substeps: int = 1, dt=None) -> Segments:
    """Cut signals on a uniform grid into segments of ``samples`` samples (a remainder at the
    end is left out): ``t`` (n,) s, ``q``/``dq``/``tau`` (n, 2), ``mask`` (n,) (1 where logged).
    A segment is kept only if its first sample was logged (its start is a logged state).
    ``dt``: the grid's spacing (s; default ``t[1] - t[0]``)."""
    t, q, dq, tau, mask = (np.asarray(a, np.float64) for a in (t, q, dq, tau, mask))
    S = len(t) // samples
    if S == 0:
        raise ValueError(f"a log of {len(t)} samples is shorter than one segment ({samples})")
    cut = lambda a: a[: S * samples].reshape(S, samples, *a.shape[1:])  # noqa: E731
    tq, qs, dqs, taus, ms = cut(t), cut(q), cut(dq), cut(tau), cut(mask)
    keep = ms[:, 0] > 0
    return Segments(
        t0=jnp.asarray(tq[keep, 0]),
        q=jnp.asarray(qs[keep]),
        tau=jnp.asarray(taus[keep, :-1]),
        x0=jnp.asarray(np.concatenate([qs[keep, 0], dqs[keep, 0]], axis=1)),
        mask=jnp.asarray(ms[keep]),
        dt=float(t[1] - t[0]) if dt is None else float(dt),
        substeps=substeps,
    )


def segment_angles(scenario, x0, t0, tau, dt: float, substeps: int = 1):
    """The joint angles (L, 2), rad, of the plant of ``scenario`` (its arm, base motion,
    friction and actuator) from the state ``x0 = (q, dq)`` (4,) at ``t0`` (s), driven by the
    torques ``tau`` (L - 1, 2), N m, each held over one interval of ``dt`` s; RK4 with
    ``substeps`` steps an interval. One segment; vmap it over segments.

    With an actuator lag the command passes through it (its state starting at the first
    command); with a torque limit the command is clipped first."""
    act = scenario.actuator
    lag = act is not None and act.time_constant is not None
    h = dt / substeps

    def command(u):
        if act is not None and act.tau_max is not None:
            return tuple(jnp.clip(u[k], -act.tau_max[k], act.tau_max[k]) for k in range(2))
        return u

    def field(t, y, u):
        q, dq = (y[0], y[1]), (y[2], y[3])
        applied = (y[4], y[5]) if lag else u
        ddq = plant_acceleration(scenario, t, q, dq, applied)
        out = (dq[0], dq[1], ddq[0], ddq[1])
        return (*out, *act.lag_rate(u, applied)) if lag else out

    def rk4(t, y, u):
        k1 = field(t, y, u)
        k2 = field(t + h / 2, tuple(a + h / 2 * b for a, b in zip(y, k1)), u)
        k3 = field(t + h / 2, tuple(a + h / 2 * b for a, b in zip(y, k2)), u)
        k4 = field(t + h, tuple(a + h * b for a, b in zip(y, k3)), u)
        return tuple(
            a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)
        )

    def interval(carry, inp):
        y, t = carry
        u = command((inp[0], inp[1]))
        for _ in range(substeps):
            y = rk4(t, y, u)
            t = t + h
        return (y, t), jnp.stack(y[:2])

    y0 = tuple(x0[i] for i in range(4))
    if lag:
        u0 = command((tau[0, 0], tau[0, 1]))
        y0 = (*y0, u0[0], u0[1])
    (_, _), qs = jax.lax.scan(interval, (y0, jnp.asarray(t0, x0.dtype)), tau)
    return jnp.concatenate([x0[None, :2], qs], axis=0)


class Identification(eqx.Module):
    """The least-squares problem: fit ``params`` of ``tree`` to ``segments``. ``weights`` (2,)
    1/rad: each joint's residual is scaled by it (the inverse of its noise's standard
    deviation, so that the weighted residual is unit white noise where the model is right)."""

    params: tuple[IdentParam, ...] = eqx.field(static=True)
    tree: ScenarioParams
    segments: Segments
    weights: Float[Array, 2]

    def theta0(self) -> np.ndarray:
        return np.array([p.start(self.tree) for p in self.params])

    def tree_at(self, theta) -> ScenarioParams:
        """The parameter tree with ``theta`` (P,) written into it (traceable)."""
        tree = self.tree
        for i, p in enumerate(self.params):
            tree = p.accessor.set(tree, p.value(theta[i]))
        return tree

    def values(self, theta) -> np.ndarray:
        """The fitted quantities in their units, (P,)."""
        return np.array([float(p.value(theta[i])) for i, p in enumerate(self.params)])

    def _segment_residual(self, theta, x0, t0, q, tau, mask):
        dtype = self.segments.q.dtype
        sc = build(self.tree_at(theta), dtype)
        qs = segment_angles(sc, x0, t0, tau, self.segments.dt, self.segments.substeps)
        return ((qs - q) * self.weights * mask[:, None]).reshape(-1)

    def residuals(self, theta, X0):
        """Weighted residuals (S, 2 L): simulated less logged angles, sample-major."""
        s = self.segments
        one = lambda x0, t0, q, tau, m: self._segment_residual(theta, x0, t0, q, tau, m)  # noqa: E731
        return jax.vmap(one)(X0, s.t0, s.q, s.tau, s.mask)

    def blocks(self, theta, X0):
        """Residuals (S, 2L) and the Jacobian's blocks: ``A`` (S, 2L, P) by ``theta``, ``B``
        (S, 2L, 4) by the segment's own start; forward mode, P + 4 tangents a segment."""
        s = self.segments
        P = theta.shape[0]

        def one(x0, t0, q, tau, m):
            f = lambda z: self._segment_residual(z[:P], z[P:], t0, q, tau, m)  # noqa: E731
            z = jnp.concatenate([theta, x0])
            J = jax.jacfwd(f)(z)
            return f(z), J[:, :P], J[:, P:]

        return jax.vmap(one)(X0, s.t0, s.q, s.tau, s.mask)

    def residual_fn(self):
        """``fn(y, args) -> (residuals (S, 2L), None)`` of ``y = (theta, X0)`` for optimistix:
        its JVP is the block product (:meth:`blocks`), computed once per linearisation."""

        @jax.custom_jvp
        def fn(theta, X0):
            return self.residuals(theta, X0)

        @fn.defjvp
        def _jvp(primals, tangents):
            theta, X0 = primals
            dtheta, dX0 = tangents
            r, A, B = self.blocks(theta, X0)
            dr = jnp.einsum("srp,p->sr", A, dtheta) + jnp.einsum("srk,sk->sr", B, dX0)
            return r, dr

        return lambda y, args: (fn(*y), None)

    def starts(self, theta, iterations: int = 3):
        """Each segment's best start ``X0*(theta)`` (S, 4): ``iterations`` Gauss-Newton steps on
        its own 4 unknowns from the logged state, every segment at once (a segment of a tenth
        of a second is close to linear in its start: three steps reach the noise floor)."""
        s = self.segments

        def one(x0, t0, q, tau, m):
            f = lambda x: self._segment_residual(theta, x, t0, q, tau, m)  # noqa: E731

            def gauss_newton(_, x):
                B = jax.jacfwd(f)(x)
                BtB = B.T @ B
                BtB = BtB + 1e-12 * jnp.trace(BtB) * jnp.eye(4, dtype=BtB.dtype)
                return x - jnp.linalg.solve(BtB, B.T @ f(x))

            # A loop, not an unrolled one: the program compiles one step (a third the time).
            return jax.lax.fori_loop(0, iterations, gauss_newton, x0)

        return jax.vmap(one)(s.x0, s.t0, s.q, s.tau, s.mask)

    def projected_fn(self, iterations: int = 3):
        """``fn(theta, args) -> (residuals (S, 2L), X0* (S, 4))`` with each segment's start
        eliminated (variable projection): the residual at ``X0*(theta)`` (:meth:`starts`), its
        JVP ``(I - B B^+) A dtheta`` per segment (the starts' own response projected out, as
        the implicit function theorem gives at the inner optimum). The optimiser then moves P
        unknowns, not P + 4 S, and its linear solves are P wide."""

        @jax.custom_jvp
        def fn(theta):
            X0 = jax.lax.stop_gradient(self.starts(theta, iterations))
            return self.residuals(theta, X0), X0

        @fn.defjvp
        def _jvp(primals, tangents):
            (theta,), (dtheta,) = primals, tangents
            X0 = jax.lax.stop_gradient(self.starts(theta, iterations))
            r, A, B = self.blocks(theta, X0)
            Ad = jnp.einsum("srp,p->sr", A, dtheta)
            BtB = jnp.einsum("srk,srl->skl", B, B)
            coef = jnp.linalg.solve(BtB, jnp.einsum("srk,sr->sk", B, Ad)[..., None])[..., 0]
            return (r, X0), (Ad - jnp.einsum("srk,sk->sr", B, coef), jnp.zeros_like(X0))

        return lambda theta, args: fn(theta)


class Fit(NamedTuple):
    """The optimum: ``theta`` (P,), ``X0`` (S, 4), the weighted residuals there (S, 2L),
    ``steps`` taken, ``converged`` (bool), ``cost`` per step (half the sum of squares)."""

    theta: np.ndarray
    X0: np.ndarray
    residuals: np.ndarray
    steps: int
    converged: bool
    costs: list


def solve(
    problem: Identification,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    max_steps: int = 60,
    progress=None,
    linear_solver=None,
    ftol: float = 1e-9,
    patience: int = 6,
    method: str = "projected",
) -> Fit:
    """Levenberg-Marquardt (optimistix) from the config's values and the logged starts, one
    jitted step at a time; ``progress(step, cost)`` after each (a callback: the command prints
    it). Stops when optimistix's test on the step and the cost is met, when two accepted steps
    in a row lowered the cost by less than a fraction ``ftol`` (the noise floor), after
    ``patience`` rejected steps in a row (the damping grown past any useful step), or at
    ``max_steps``."""
    import lineax as lx
    import optimistix as optx

    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=linear_solver or lx.QR())
    dtype = problem.segments.q.dtype
    theta0 = jnp.asarray(problem.theta0(), dtype)
    if method == "projected":
        fn = problem.projected_fn()
        y = theta0
    elif method == "joint":
        fn = problem.residual_fn()
        y = (theta0, jnp.asarray(problem.segments.x0, dtype))
    else:
        raise ValueError(f"method: expected 'projected' or 'joint', got {method!r}")
    f_struct = jax.ShapeDtypeStruct(
        problem.segments.q.shape[:1] + (2 * problem.segments.length,), dtype
    )
    options, tags = {}, frozenset()
    aux_struct = (
        jax.ShapeDtypeStruct(problem.segments.x0.shape, dtype) if method == "projected" else None
    )
    state = solver.init(fn, y, None, options, f_struct, aux_struct, tags)

    @eqx.filter_jit
    def step(y, state):
        y, state, aux = solver.step(fn, y, None, options, state, tags)
        done, result = solver.terminate(fn, y, None, options, state, tags)
        # The cost at the last accepted point (y), whose residual the state keeps.
        return y, state, done, 0.5 * jnp.sum(state.f_info.residual**2), aux

    # Each step evaluates (and linearises) the trial point of the step before and keeps it or
    # not; the first keeps the start, so its cost is the start's.
    y, state, done, c, aux = step(y, state)
    costs = [float(c)]
    n, best, gains, rejected = 0, costs[0], [], 0
    while not bool(done) and n < max_steps:
        y, state, done, c, aux = step(y, state)
        done = bool(done)
        n += 1
        costs.append(float(c))
        if progress is not None:
            progress(n, costs[-1])
        if costs[-1] < best:
            gains.append((best - costs[-1]) / costs[-1])
            best, rejected = costs[-1], 0
        else:
            rejected += 1
        small = len(gains) >= 2 and max(gains[-2:]) <= ftol
        if small or rejected >= patience:
            done = True
    # The accepted point's residual and starts, as the last step kept them.
    theta, X0 = (np.asarray(y), np.asarray(aux)) if method == "projected" else map(np.asarray, y)
    r = np.asarray(state.f_info.residual)
    return Fit(theta, X0, r, n, bool(done), costs)


@eqx.filter_jit
def blocks_at(problem: Identification, theta, X0):
    """:meth:`Identification.blocks` compiled (the problem's arrays traced, its structure
    static): ``(r, A, B)`` at ``(theta, X0)``."""
    return problem.blocks(theta, X0)


def covariance(problem: Identification, fit: Fit, weights=None):
    """The parameters' covariance (P, P) in ``theta``'s coordinates (log for a positive one),
    ``s^2 (J^T J)^-1``'s ``theta`` block at the optimum, ``s^2`` the weighted residuals' mean
    square (degrees of freedom counted); with ``weights`` (2,) the Jacobian is reweighted first
    (each joint's noise as the fit's residuals estimate it). Also the Jacobian's column norms by
    ``theta`` (P,): a zero column is a parameter the log does not depend on."""
    prob = problem if weights is None else eqx.tree_at(lambda p: p.weights, problem, weights)
    theta, X0 = jnp.asarray(fit.theta), jnp.asarray(fit.X0)
    r, A, B = (np.asarray(a) for a in blocks_at(prob, theta, X0))
    S, R, P = A.shape
    # J = [A | blockdiag(B)]: the normal matrix's theta block after eliminating each
    # segment's start (a Schur complement: the starts are nuisance parameters).
    N = np.zeros((P, P))
    for s in range(S):
        BtB = B[s].T @ B[s]
        BtA = B[s].T @ A[s]
        N += A[s].T @ A[s] - BtA.T @ np.linalg.solve(BtB, BtA)
    dof = max(1, r.size - P - 4 * S)
    s2 = float(np.sum(r**2)) / dof
    cov = s2 * np.linalg.inv(N)
    return cov, np.sqrt(np.sum(A**2, axis=(0, 1))), s2


def whiteness(res, lags: int = 20):
    """Per joint, the residual's autocorrelation at lags 1..``lags`` within segments (averaged
    over them) and the Ljung-Box statistic ``Q = n (n + 2) sum rho_k^2 / (n - k)``, ``n`` the
    samples: under white noise Q follows chi-squared with ``lags`` degrees of freedom. ``res``
    (S, L, 2). Returns a list of dicts (one a joint)."""
    res = np.asarray(res)
    S, L, _ = res.shape
    out = []
    for j in range(res.shape[2]):
        e = res[:, :, j] - res[:, :, j].mean(axis=1, keepdims=True)
        var = np.sum(e * e)
        rho = np.array([np.sum(e[:, k:] * e[:, :-k]) / var for k in range(1, lags + 1)])
        n = S * L
        Q = n * (n + 2) * float(np.sum(rho**2 / (n - np.arange(1, lags + 1))))
        out.append({"rho": rho, "ljung_box": Q, "lags": lags})
    return out
