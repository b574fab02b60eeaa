"""The whole robot's dynamics on scalars (docs/free_flight.md §3 and §8): the same algorithms as
:mod:`.floating` (RNEA, CRBA, the Cholesky solve), written on :mod:`.scalars` so that under
``vmap`` every operation is one elementwise operation on the lanes and the robot's known zeros
emit no work.

:func:`unpack` turns a :class:`~.floating.FreeFlyer` into a :class:`ScalarFlyer` (its leaves as
scalars, the literal zeros of the chain's geometry in place: each link runs along its frame's
x, each joint turns about its frame's z); :func:`accelerations` is then
:func:`.floating.accelerations` on a :class:`ScalarState`. Both agree with the array route to a
few roundings (``tests/test_free_flight.py``). One trajectory per call; batch with ``jax.vmap``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import scalars as s
from .floating import FreeFlyer, FreeState
from .kinematics import R_B0
from .trig import sincos_vectorised

__all__ = [
    "ScalarFlyer",
    "ScalarState",
    "unpack",
    "unpack_state",
    "pack_state",
    "rotation",
    "cos_sin",
    "joint_frames",
    "mass_matrix",
    "inverse_dynamics",
    "chol_solve",
    "accelerations",
    "ScalarTerms",
    "terms",
    "first_moment",
    "quat_integrate",
    "dexp_inv",
    "rk4_step",
    "rkmk_increments",
    "rkmk_apply",
    "RK4_TABLEAU",
    "HEUN_TABLEAU",
    "EULER_TABLEAU",
]

_RB0 = tuple(tuple(float(x) for x in row) for row in R_B0)
_EZ = (0.0, 0.0, 1.0)


class ScalarFlyer(NamedTuple):
    """A :class:`~.floating.FreeFlyer` as scalars: the body's ``(mass, first moment (3),
    inertia about the body origin (3x3))`` and each link's about its joint in link axes (the
    payload in the last), the joints' offsets (``mount`` then ``(l_i, 0, 0)``), gravity."""

    body: tuple
    links: tuple
    offsets: tuple
    g: object
    #: The last link's length: its end (the end effector) is at ``(tip, 0, 0)`` in its axes.
    tip: object = 0.0


class ScalarState(NamedTuple):
    """:class:`~.floating.FreeState` as tuples of scalars: ``p, v, w`` (3), ``quat`` (4),
    ``q, dq`` (n)."""

    p: tuple
    quat: tuple
    v: tuple
    w: tuple
    q: tuple
    dq: tuple


def _about_origin(m, c, I_c):
    """(m, h, I_o) of a body of mass m, centre c, inertia I_c about it: I_o = I_c + m (|c|^2 1
    - c c^T)."""
    cc = s.dot(c, c)
    I = tuple(
        tuple(
            s.add(I_c[i][j], s.mul(m, s.sub(cc if i == j else 0.0, s.mul(c[i], c[j]))))
            for j in range(3)
        )
        for i in range(3)
    )
    return m, s.vscale(m, c), I


def _add_inertia(a, b):
    return (
        s.add(a[0], b[0]),
        s.vadd(a[1], b[1]),
        tuple(s.vadd(x, y) for x, y in zip(a[2], b[2])),
    )


def unpack(robot: FreeFlyer) -> ScalarFlyer:
    """The robot's parameters as scalars (one slice per entry), with the chain's literal
    zeros: a link's centre and length lie along its frame's x."""
    ch, b = robot.chain, robot.body
    n = ch.n
    body = _about_origin(b.mass, s.unpack_vector(b.com), s.unpack_matrix(b.inertia))
    links, offsets = [], [s.unpack_vector(ch.mount)]
    for i in range(n):
        c = (ch.lc[i], 0.0, 0.0)
        inertia = _about_origin(ch.m[i], c, s.unpack_matrix(ch.inertia[i]))
        if i == n - 1:
            tip = (ch.l[i], 0.0, 0.0)
            pay = _about_origin(ch.payload_mass, tip, s.unpack_matrix(ch.payload_inertia))
            inertia = _add_inertia(inertia, pay)
        links.append(inertia)
        if i < n - 1:
            offsets.append((ch.l[i], 0.0, 0.0))
    return ScalarFlyer(body, tuple(links), tuple(offsets), robot.g, ch.l[n - 1])


def _tip(sf: ScalarFlyer):
    return (sf.tip, 0.0, 0.0)


def unpack_state(x: FreeState) -> ScalarState:
    """A :class:`~.floating.FreeState` of arrays as scalars."""
    return ScalarState(*(s.unpack_vector(a) for a in x))


def pack_state(x: ScalarState, like: FreeState) -> FreeState:
    """The arrays of a :class:`ScalarState` (``like`` gives the dtype of any literal)."""
    return FreeState(*(jnp.stack([s.to_value(e, a[0]) for e in v]) for v, a in zip(x, like)))


def rotation(quat):
    """The rotation matrix (rows of scalars) of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = quat
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def cos_sin(q):
    """``[(cos q_i, sin q_i)]`` of the joints' angles (a tuple of scalars), vectorisable."""
    return [sincos_vectorised(a)[::-1] for a in q]


def joint_frames(sf: ScalarFlyer, cos_sin):
    """Each joint's ``(E, r)`` from its parent (:func:`.floating.joint_frames`), from the
    joints' ``(cos q_i, sin q_i)``: E = Rz(q)^T (R_B0 Rz(q))^T for the first."""
    out = []
    for i, (c, sn) in enumerate(cos_sin):
        Rz_T = ((c, sn, 0.0), (s.neg(sn), c, 0.0), (0.0, 0.0, 1.0))
        E = s.mm(Rz_T, s.transpose(_RB0)) if i == 0 else Rz_T
        out.append((E, sf.offsets[i]))
    return out


def _apply_inertia(inertia, w, v):
    m, h, I = inertia
    return s.vadd(s.mv(I, w), s.cross(h, v)), s.vsub(s.vscale(m, v), s.cross(h, w))


def _skew(a):
    return ((0.0, s.neg(a[2]), a[1]), (a[2], 0.0, s.neg(a[0])), (s.neg(a[1]), a[0], 0.0))


def _inertia_to_parent(inertia, E, r):
    m, h, I = inertia
    hp = s.mtv(E, h)
    Ir = s.mm(s.transpose(E), s.mm(I, E))
    Sr, Sh = _skew(r), _skew(hp)
    A, B, C = s.mm(Sr, Sh), s.mm(Sh, Sr), s.mm(Sr, Sr)
    Ip = tuple(
        tuple(s.sub(s.sub(s.sub(Ir[i][j], A[i][j]), B[i][j]), s.mul(m, C[i][j])) for j in range(3))
        for i in range(3)
    )
    return m, s.vadd(hp, s.vscale(m, r)), Ip


def _force_to_parent(n, f, E, r):
    fp = s.mtv(E, f)
    return s.vadd(s.mtv(E, n), s.cross(r, fp)), fp


def mass_matrix(sf: ScalarFlyer, frames):
    """``H`` (rows of scalars, 6 + n square) for ``nu = [w, v, dq]``, by the composite-rigid-
    body algorithm (:func:`.floating.mass_matrix`); ``frames`` from :func:`joint_frames`."""
    n = len(sf.links)
    comp = list(sf.links)
    for i in reversed(range(1, n)):
        comp[i - 1] = _add_inertia(comp[i - 1], _inertia_to_parent(comp[i], *frames[i]))
    m, h, I = _add_inertia(sf.body, _inertia_to_parent(comp[0], *frames[0]))
    Sh = _skew(h)
    N = 6 + n
    H = [[0.0] * N for _ in range(N)]
    for i in range(3):
        for j in range(3):
            H[i][j] = I[i][j]
            H[i][3 + j] = Sh[i][j]
            H[3 + i][j] = s.neg(Sh[i][j])
        H[3 + i][3 + i] = m
    for i in range(n):
        _, hi, Ii = comp[i]
        fn, ff = s.mv(Ii, _EZ), s.vneg(s.cross(hi, _EZ))
        H[6 + i][6 + i] = fn[2]
        for j in reversed(range(i)):
            fn, ff = _force_to_parent(fn, ff, *frames[j + 1])
            H[6 + i][6 + j] = H[6 + j][6 + i] = fn[2]
        fn, ff = _force_to_parent(fn, ff, *frames[0])
        for k, x in enumerate(fn + ff):
            H[k][6 + i] = H[6 + i][k] = x
    return tuple(tuple(r) for r in H)


def inverse_dynamics(sf: ScalarFlyer, frames, R, nu, dnu=None, gravity=True, tip_wrench=None):
    """The generalised force ``u`` (a tuple of 6 + n) that gives ``dnu`` (None: zero, the bias
    ``h``), by the recursive Newton-Euler algorithm (:func:`.floating.inverse_dynamics`);
    ``R`` the body's attitude (rows), ``nu`` a tuple of 6 + n, ``tip_wrench`` a force (N) and
    moment (N m) in the earth frame (a 6-tuple) applied to the end effector, or None."""
    n = len(sf.links)
    dnu = (0.0,) * (6 + n) if dnu is None else dnu
    w0, v0 = nu[0:3], nu[3:6]
    aw0, av0 = dnu[0:3], dnu[3:6]
    if gravity:
        av0 = s.vadd(av0, s.vscale(sf.g, R[2]))  # R^T (0, 0, g)

    def net(inertia, w, v, aw, av):
        hw, hv = _apply_inertia(inertia, w, v)
        fw, fv = _apply_inertia(inertia, aw, av)
        return (
            s.vadd(s.vadd(fw, s.cross(w, hw)), s.cross(v, hv)),
            s.vadd(fv, s.cross(w, hv)),
        )

    vel, acc = [(w0, v0)], [(aw0, av0)]
    for i in range(n):
        E, r = frames[i]
        (wp, vp), (awp, avp) = vel[-1], acc[-1]
        s_dq = (0.0, 0.0, nu[6 + i])
        w = s.vadd(s.mv(E, wp), s_dq)
        v = s.mv(E, s.vsub(vp, s.cross(r, wp)))
        aw = s.vadd(s.vadd(s.mv(E, awp), (0.0, 0.0, dnu[6 + i])), s.cross(w, s_dq))
        av = s.vadd(s.mv(E, s.vsub(avp, s.cross(r, awp))), s.cross(v, s_dq))
        vel.append((w, v))
        acc.append((aw, av))
    forces = [net(sf.body, *vel[0], *acc[0])]
    for i in range(n):
        forces.append(net(sf.links[i], *vel[i + 1], *acc[i + 1]))
    if tip_wrench is not None:
        # The last link's axes in the earth frame: R R_B0 Rz(q_1) ... Rz(q_n) = R E_1^T ... E_n^T.
        Rn = R
        for E, _ in frames:
            Rn = s.mm(Rn, s.transpose(E))
        f_l = s.mtv(Rn, tip_wrench[0:3])
        n_l = s.vadd(s.mtv(Rn, tip_wrench[3:6]), s.cross(_tip(sf), f_l))
        fn, ff = forces[n]
        forces[n] = (s.vsub(fn, n_l), s.vsub(ff, f_l))
    tau = [None] * n
    for i in reversed(range(n)):
        fn, ff = forces[i + 1]
        tau[i] = fn[2]
        pn, pf = _force_to_parent(fn, ff, *frames[i])
        forces[i] = (s.vadd(forces[i][0], pn), s.vadd(forces[i][1], pf))
    return forces[0][0] + forces[0][1] + tuple(tau)


def chol_solve(H, b):
    """Solve ``H x = b`` (H rows of scalars, symmetric positive definite; b a tuple) by an
    unrolled Cholesky factorisation (:func:`.floating.chol_solve`)."""
    N = len(b)
    L = [[0.0] * N for _ in range(N)]
    inv = [None] * N
    for j in range(N):
        d = H[j][j]
        for k in range(j):
            d = s.sub(d, s.mul(L[j][k], L[j][k]))
        inv[j] = s.rsqrt(d)
        for i in range(j + 1, N):
            x = H[i][j]
            for k in range(j):
                x = s.sub(x, s.mul(L[i][k], L[j][k]))
            L[i][j] = s.mul(x, inv[j])
    y = [None] * N
    for i in range(N):
        x = b[i]
        for k in range(i):
            x = s.sub(x, s.mul(L[i][k], y[k]))
        y[i] = s.mul(x, inv[i])
    x = [None] * N
    for i in reversed(range(N)):
        z = y[i]
        for k in range(i + 1, N):
            z = s.sub(z, s.mul(L[k][i], x[k]))
        x[i] = s.mul(z, inv[i])
    return tuple(x)


class ScalarTerms(NamedTuple):
    """The dynamics' terms at one state on scalars (:class:`.floating.Terms`): ``R`` (rows),
    the joints' ``frames``, ``nu`` (6 + n), ``H`` (rows) and ``h`` (6 + n)."""

    R: tuple
    frames: list
    nu: tuple
    H: tuple
    h: tuple


def terms(sf: ScalarFlyer, x: ScalarState, tip_wrench=None) -> ScalarTerms:
    """:class:`ScalarTerms` of ``x``: what the dynamics and a model-based flight controller
    both need, computed once. ``tip_wrench``: a force and moment (6-tuple, earth frame) the
    end effector's surroundings apply to it (None: none)."""
    R = rotation(x.quat)
    frames = joint_frames(sf, cos_sin(x.q))
    nu = x.w + s.mtv(R, x.v) + x.dq
    h = inverse_dynamics(sf, frames, R, nu, tip_wrench=tip_wrench)
    return ScalarTerms(R, frames, nu, mass_matrix(sf, frames), h)


def accelerations(sf: ScalarFlyer, x: ScalarState, u, at: ScalarTerms | None = None):
    """``(dv, dw, ddq)`` (tuples of scalars) under the generalised force ``u`` (a tuple of
    6 + n), as :func:`.floating.accelerations`: the body origin's acceleration in the earth
    frame, the body's angular acceleration in body axes, the joints'; ``at`` the state's
    :class:`ScalarTerms` when they are known already."""
    at = terms(sf, x) if at is None else at
    dnu = chol_solve(at.H, tuple(s.sub(a, b) for a, b in zip(u, at.h)))
    dv = s.mv(at.R, s.vadd(dnu[3:6], s.cross(x.w, at.nu[3:6])))
    return dv, dnu[0:3], dnu[6:]


def first_moment(sf: ScalarFlyer, frames):
    """The whole robot's first moment of mass about the body origin, body axes (a 3-tuple, kg
    m: :func:`.floating.first_moment`), carried from the tip to the body as in the
    composite-rigid-body algorithm (``h' = E^T h + m r``)."""
    n = len(sf.links)
    m, h = sf.links[n - 1][0], sf.links[n - 1][1]
    for i in reversed(range(n)):
        E, r = frames[i]
        h = s.vadd(s.mtv(E, h), s.vscale(m, r))
        parent = sf.body if i == 0 else sf.links[i - 1]
        m, h = s.add(m, parent[0]), s.vadd(h, parent[1])
    return h


# --------------------------------------------------------------------------- the time step
def _quat_multiply(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_integrate(quat, theta):
    """``quat * exp(theta)``, renormalised (:func:`.rotation.quat_integrate` on scalars)."""
    a2 = s.dot(theta, theta)
    small = a2 < 1e-8
    a = jnp.sqrt(jnp.where(small, 1.0, a2))
    half = 0.5 * a
    sin_half, cos_half = sincos_vectorised(half)
    sn = jnp.where(small, 0.5 - a2 / 48.0, sin_half / a)
    c = jnp.where(small, 1.0 - a2 / 8.0, cos_half)
    out = _quat_multiply(quat, (c, *s.vscale(sn, theta)))
    return s.vscale(s.rsqrt(s.dot(out, out)), out)


def dexp_inv(theta, w):
    """:func:`.rotation.dexp_inv` on scalars: ``w + 1/2 theta x w + 1/12 theta x (theta x w)``."""
    tw = s.cross(theta, w)
    return s.vadd(s.vadd(w, s.vscale(0.5, tw)), s.vscale(1.0 / 12.0, s.cross(theta, tw)))


#: Explicit Runge-Kutta tableaux whose every stage reads only the one before (the form the
#: manifold step's single stage loop takes), each ``(A, B, C)``: ``A[i]`` the next stage's offset
#: from the step's start along stage i's slope (a fraction of h; the last unused), ``B[i]`` stage
#: i's weight, ``C[i]`` its time (a fraction of h). Orders 4, 2 and 1.
RK4_TABLEAU = ((0.5, 0.5, 1.0, 0.0), (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0),
               (0.0, 0.5, 0.5, 1.0))  # fmt: skip
HEUN_TABLEAU = ((1.0, 0.0), (0.5, 0.5), (0.0, 1.0))
EULER_TABLEAU = ((0.0,), (1.0,), (0.0,))


def _axpy(y, a, d):
    """``y + a d`` over tuples (nested), folding literals."""
    if isinstance(y, tuple):
        out = (_axpy(yi, a, di) for yi, di in zip(y, d))
        return type(y)._make(out) if hasattr(y, "_fields") else tuple(out)
    return s.add(y, s.mul(a, d))


class _Stages(NamedTuple):
    """The stage loop's carry: the next stage's state ``x`` and auxiliaries ``z``, its attitude
    offset ``theta`` in the algebra, and the weighted sums so far of the rates ``(v, dtheta,
    dq)``, the accelerations ``(dv, dw, ddq)`` and the auxiliaries' rates."""

    x: ScalarState
    z: tuple
    theta: tuple
    d_rates: tuple
    d_accs: tuple
    d_aux: tuple


def rkmk_increments(field, x0: ScalarState, aux0: tuple, h, tableau=RK4_TABLEAU, lie=True):
    """The stages of one step of the manifold Runge-Kutta (Munthe-Kaas) method of ``tableau``
    (:data:`RK4_TABLEAU`, :data:`HEUN_TABLEAU`, :data:`EULER_TABLEAU`) on scalars, and what
    they add over the step: ``((dp, dtheta, dq), (dv, dw, ddq), daux)``, ``dtheta`` the
    attitude's increment in the Lie algebra (rad, body axes) and the rest vector increments.

    ``field(x, aux, c) -> ((dv, dw, ddq), daux)`` at the stage's state, ``c`` its time since
    the step's start (a fraction of ``h``: for RK4 0, h/2, h/2, h); ``aux`` a tuple (nested) of
    scalars in a vector space that move with the robot. The stages run as one loop
    (``lax.scan``), so the program holds the field once. ``lie``: the slope of the attitude's
    coordinates through ``dexp^-1`` (the Munthe-Kaas correction; False: the body rate itself)."""
    dtype = jnp.result_type(x0.v[0])
    coef = tuple(jnp.asarray(c, dtype) * h for c in tableau)

    def stage(carry: _Stages, co):
        x, z, theta, d_rates, d_accs, d_aux = carry
        a, b, c = co
        (dv, dw, ddq), dz = field(x, z, c)
        dth = dexp_inv(theta, x.w) if lie else x.w
        d_rates = _axpy(d_rates, b, (x.v, dth, x.dq))
        d_accs = _axpy(d_accs, b, (dv, dw, ddq))
        d_aux = _axpy(d_aux, b, dz)
        theta = s.vscale(a, dth)
        x = ScalarState(
            p=_axpy(x0.p, a, x.v),
            quat=quat_integrate(x0.quat, theta),
            v=_axpy(x0.v, a, dv),
            w=_axpy(x0.w, a, dw),
            q=_axpy(x0.q, a, x.dq),
            dq=_axpy(x0.dq, a, ddq),
        )
        return _Stages(x, _axpy(aux0, a, dz), theta, d_rates, d_accs, d_aux), None

    zeros = lambda t: jax.tree_util.tree_map(lambda v: jnp.zeros((), dtype), t)  # noqa: E731
    d0 = zeros((x0.v, x0.w, x0.dq))
    init = _Stages(x0, aux0, zeros(x0.w), d0, d0, zeros(aux0))
    out, _ = jax.lax.scan(stage, init, coef)
    return out.d_rates, out.d_accs, out.d_aux


def rkmk_apply(x0: ScalarState, aux0: tuple, increments):
    """``(x1, aux1)``: the state after a step's :func:`rkmk_increments` (the attitude composed
    with the exponential of its increment, the rest added)."""
    (dp, dth, dqq), (dv, dw, ddq), dz = increments
    x1 = ScalarState(
        p=s.vadd(x0.p, dp),
        quat=quat_integrate(x0.quat, dth),
        v=s.vadd(x0.v, dv),
        w=s.vadd(x0.w, dw),
        q=s.vadd(x0.q, dqq),
        dq=s.vadd(x0.dq, ddq),
    )
    return x1, _axpy(aux0, 1.0, dz)


def rk4_step(field, x0: ScalarState, aux0: tuple, h, lie: bool = True):
    """One step of the manifold RK4 (:func:`.floating.rk4_step`) on scalars: ``(x1, aux1)``
    (:func:`rkmk_increments` of :data:`RK4_TABLEAU`, then :func:`rkmk_apply`)."""
    return rkmk_apply(x0, aux0, rkmk_increments(field, x0, aux0, h, RK4_TABLEAU, lie))
