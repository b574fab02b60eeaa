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
on ``theta`` and its own start only): :meth:`Identification.blocks` computes each segment's
block by forward mode, P + 4 tangents, and :func:`solve`'s Levenberg-Marquardt eliminates the
starts segment by segment (a Schur complement), so that each step solves a P-square system.
:func:`solve_optimistix` is the same problem through optimistix's dense solver, kept as the
measured reference; :func:`covariance` and :func:`whiteness` say how well the fit pins each
parameter down and whether what is left is noise.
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
    "friction_rate",
    "stable_substeps",
    "segment_angles",
    "solve",
    "solve_optimistix",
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
        x = np.asarray(self.accessor.leaf(tree), np.float64)
        x = float(x if self.accessor.index is None else x[..., self.accessor.index])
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


def cut_segments(t, q, dq, tau, mask, samples: int, substeps: int = 4, dt=None) -> Segments:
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
        if substeps == 1:
            y, t = rk4(t, y, u), t + h
        else:  # a loop, not unrolled: the program traces (and compiles) one RK4 step
            y, t = jax.lax.fori_loop(
                0, substeps, lambda _, c: (rk4(c[1], c[0], u), c[1] + h), (y, t)
            )
        return (y, t), jnp.stack(y[:2])

    y0 = tuple(x0[i] for i in range(4))
    if lag:
        u0 = command((tau[0, 0], tau[0, 1]))
        y0 = (*y0, u0[0], u0[1])
    (_, _), qs = jax.lax.scan(interval, (y0, jnp.asarray(t0, x0.dtype)), tau)
    return jnp.concatenate([x0[None, :2], qs], axis=0)


def friction_rate(scenario, q) -> float:
    """The fastest rate (1/s) at which the friction brings the joints' velocities to rest near
    zero velocity: the largest eigenvalue of ``M(q)^-1 K`` over the angles ``q`` (n, 2), ``K``
    the friction's slope there (``coulomb / width + viscous`` a joint, for a smooth sign of
    ``width``; ``viscous`` for an exact one): what :func:`stable_substeps` keeps RK4 stable
    on."""
    from ..control.sign import ExactSign
    from ..model.dynamics import bias

    d = scenario.disturbance
    smooth = not isinstance(d.sign, ExactSign)
    k = np.asarray(d.viscous, np.float64) + (
        np.asarray(d.coulomb, np.float64) / float(d.sign.width) if smooth else 0.0
    )
    M = np.asarray(
        jax.vmap(lambda qi: bias(scenario.plant, qi, jnp.zeros_like(qi))[0])(jnp.asarray(q))
    )
    rates = np.linalg.eigvals(np.linalg.solve(M, np.diag(k)[None]))
    return float(np.max(np.abs(rates)))


def stable_substeps(rate: float, dt: float, minimum: int = 4, h_rate: float = 2.5) -> int:
    """RK4 steps a log interval of ``dt`` s so that ``h rate <= h_rate`` (RK4 is stable on a
    decay up to 2.78), at least ``minimum``. Past the limit a joint at rest does not stick in
    the model: its velocity chatters about zero, and the fit's Jacobian through that chatter
    (measured: 1e10 where 1e5 is usual) stalls Levenberg-Marquardt far from the minimum."""
    return max(minimum, int(math.ceil(dt * rate / h_rate)))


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
        """The fitted quantities in their units, (P,) (NumPy: no program is compiled)."""
        th = np.asarray(theta, np.float64)
        return np.array([np.exp(th[i]) if p.log else th[i] for i, p in enumerate(self.params)])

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


class Fit(NamedTuple):
    """The optimum: ``theta`` (P,), ``X0`` (S, 4), the weighted residuals there (S, 2L),
    ``steps`` taken, ``converged`` (bool), ``cost`` per step (half the sum of squares), and the
    Jacobian's blocks there, ``A`` (S, 2L, P) and ``B`` (S, 2L, 4) (what :func:`covariance`
    reads)."""

    theta: np.ndarray
    X0: np.ndarray
    residuals: np.ndarray
    steps: int
    converged: bool
    costs: list
    A: np.ndarray
    B: np.ndarray


def _schur(r, A, B, lam):
    """The damped Gauss-Newton step of the joint problem, its start blocks eliminated segment
    by segment (a Schur complement, as bundle adjustment does): solves
    ``(J^T J + lam D) d = -J^T r`` for ``d = (dtheta (P,), dX0 (S, 4))`` with
    ``J = [A | blockdiag(B)]`` and ``D`` the diagonal of ``J^T J`` (Marquardt's scaling).
    Returns the step and the decrease the linear model predicts for half the sum of squares."""
    P = A.shape[-1]
    AtA = jnp.einsum("srp,srq->spq", A, A)
    BtB = jnp.einsum("srk,srl->skl", B, B)
    BtA = jnp.einsum("srk,srp->skp", B, A)
    Atr = jnp.einsum("srp,sr->sp", A, r)
    Btr = jnp.einsum("srk,sr->sk", B, r)
    # (B^T B + lam diag(B^T B))^+ per segment, by its eigenvalues: a start the segment barely
    # depends on (a joint held still by its friction: that velocity's column vanishes) is left
    # alone by the step instead of turning the elimination into noise.
    eye4 = jnp.eye(4, dtype=r.dtype)
    w, V = jnp.linalg.eigh(BtB + lam * BtB * eye4)
    keep = w > 1e-12 * jnp.max(w, axis=-1, keepdims=True)
    inv = jnp.einsum("ski,si,sli->skl", V, jnp.where(keep, 1.0 / jnp.where(keep, w, 1.0), 0.0), V)
    Binv_BtA = jnp.einsum("skl,slp->skp", inv, BtA)  # (S, 4, P)
    Binv_Btr = jnp.einsum("skl,sl->sk", inv, Btr)  # (S, 4)
    N = AtA.sum(0)
    N_red = N + lam * jnp.diag(jnp.diag(N)) - jnp.einsum("skp,skq->pq", BtA, Binv_BtA)
    g_red = Atr.sum(0) - jnp.einsum("skp,sk->p", BtA, Binv_Btr)
    dtheta = -jnp.linalg.solve(N_red + 1e-14 * jnp.trace(N) / P * jnp.eye(P, dtype=r.dtype), g_red)
    dX = -Binv_Btr - jnp.einsum("skp,p->sk", Binv_BtA, dtheta)
    # The linear model's decrease: -d^T g - 1/2 |J d|^2.
    Jd = jnp.einsum("srp,p->sr", A, dtheta) + jnp.einsum("srk,sk->sr", B, dX)
    gd = jnp.dot(Atr.sum(0), dtheta) + jnp.sum(Btr * dX)
    return dtheta, dX, -gd - 0.5 * jnp.sum(Jd**2)


@eqx.filter_jit
def _trial(problem, theta, X0, r, A, B, lam):
    """A damped step from ``(theta, X0)`` with the linearisation ``(r, A, B)`` there: the new
    point, its cost and the cost the linear model predicted."""
    dtheta, dX, predicted = _schur(r, A, B, lam)
    theta1, X1 = theta + dtheta, X0 + dX
    r1 = problem.residuals(theta1, X1)
    return theta1, X1, 0.5 * jnp.sum(r1**2), predicted


def solve(
    problem: Identification,
    max_steps: int = 100,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    progress=None,
) -> Fit:
    """Levenberg-Marquardt on the joint problem ``(theta, X0)`` from the config's values and the
    logged starts, its linear solves structured (:func:`_schur`: P + 4 unknowns a segment, not a
    dense (P + 4 S)-square system). Each step linearises once (:meth:`Identification.blocks`,
    forward mode, P + 4 tangents) and tries damped steps until one lowers the cost (Nielsen's
    damping update); ``progress(step, cost)`` after each accepted step. Stops when an accepted
    step lowers the cost by less than a fraction ``ftol`` or moves every unknown by less than
    ``xtol`` of its size, or at ``max_steps`` linearisations."""
    dtype = problem.segments.q.dtype
    theta = jnp.asarray(problem.theta0(), dtype)
    X0 = jnp.asarray(problem.segments.x0, dtype)
    r, A, B = blocks_at(problem, theta, X0)
    cost = float(0.5 * np.sum(np.asarray(r) ** 2))
    costs, lam, nu, n, converged = [cost], 1e-3, 2.0, 0, False
    while n < max_steps and not converged:
        n += 1
        for _ in range(30):  # damped tries at this linearisation
            theta1, X1, c1, predicted = _trial(problem, theta, X0, r, A, B, jnp.asarray(lam, dtype))
            c1, predicted = float(c1), float(predicted)
            rho = (cost - c1) / predicted if predicted > 0 else -1.0
            if np.isfinite(c1) and rho > 0:
                break
            lam, nu = lam * nu, 2.0 * nu
        else:
            converged = True  # no damping lowers the cost: a minimum to working precision
            break
        lam, nu = lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 2.0
        moved = max(
            float(np.max(np.abs(np.asarray(theta1) - np.asarray(theta)) / (np.abs(theta) + 1e-3))),
            float(np.max(np.abs(np.asarray(X1) - np.asarray(X0)) / (np.abs(X0) + 1e-3))),
        )
        converged = (cost - c1) <= ftol * c1 or moved <= xtol
        theta, X0, cost = theta1, X1, c1
        costs.append(cost)
        if progress is not None:
            progress(n, cost)
        r, A, B = blocks_at(problem, theta, X0)
    theta, X0, r, A, B = (np.asarray(a) for a in (theta, X0, r, A, B))
    return Fit(theta, X0, r, n, converged, costs, A, B)


def solve_optimistix(problem: Identification, rtol=1e-8, atol=1e-8, max_steps: int = 60) -> Fit:
    """The same joint problem through optimistix's Levenberg-Marquardt, its Jacobian the block
    product (:meth:`Identification.residual_fn`) and its damped step a dense QR of the whole
    (S 2L) x (P + 4 S) system: the library's general route, kept as the measured reference
    (docs/identify.md: the dense solve costs most of its step)."""
    import optimistix as optx

    dtype = problem.segments.q.dtype
    y = (jnp.asarray(problem.theta0(), dtype), jnp.asarray(problem.segments.x0, dtype))
    sol = optx.least_squares(
        problem.residual_fn(),
        optx.LevenbergMarquardt(rtol=rtol, atol=atol),
        y,
        has_aux=True,
        max_steps=max_steps,
        throw=False,
    )
    theta, X0 = (np.asarray(a) for a in sol.value)
    r, A, B = (np.asarray(a) for a in blocks_at(problem, jnp.asarray(theta), jnp.asarray(X0)))
    steps = int(sol.stats["num_steps"])
    ok = bool(sol.result == optx.RESULTS.successful)
    return Fit(theta, X0, r, steps, ok, [float(0.5 * np.sum(r**2))], A, B)


@eqx.filter_jit
def blocks_at(problem: Identification, theta, X0):
    """:meth:`Identification.blocks` compiled (the problem's arrays traced, its structure
    static): ``(r, A, B)`` at ``(theta, X0)``."""
    return problem.blocks(theta, X0)


def covariance(problem: Identification, fit: Fit, weights=None):
    """The parameters' covariance (P, P) in ``theta``'s coordinates (log for a positive one),
    ``s^2 (J^T J)^-1``'s ``theta`` block at the optimum, and ``s^2``, the weighted residuals'
    mean square over their degrees of freedom (the logged samples' residuals less the unknowns:
    a row in a gap is zero and does not count).
    With ``weights`` (2,) each joint's rows are reweighted first (its noise as the fit's
    residuals estimate it): the residual and the blocks are linear in the weights, so the fit's
    own ``r``, ``A``, ``B`` are rescaled rather than computed again."""
    r, A, B = fit.residuals, fit.A, fit.B
    S, R, P = A.shape
    if weights is not None:
        scale = np.tile(np.asarray(weights) / np.asarray(problem.weights), R // 2)  # sample-major
        r, A, B = r * scale, A * scale[:, None], B * scale[:, None]
    # J = [A | blockdiag(B)]: the normal matrix's theta block after eliminating each
    # segment's start (a Schur complement: the starts are nuisance parameters).
    N = np.zeros((P, P))
    for s in range(S):
        BtA = B[s].T @ A[s]
        # The pseudo-inverse: a start the segment does not depend on takes nothing away.
        N += A[s].T @ A[s] - BtA.T @ np.linalg.pinv(B[s].T @ B[s], rcond=1e-12) @ BtA
    observed = 2 * float(np.sum(np.asarray(problem.segments.mask)))  # a gap's rows carry nothing
    dof = max(1.0, observed - P - 4 * S)
    s2 = float(np.sum(r**2)) / dof
    return s2 * np.linalg.inv(N), s2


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
