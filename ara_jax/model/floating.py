"""The whole aerial robot: a free-flying rigid body carrying an n-link arm (docs/free_flight.md).

Coordinates (docs/free_flight.md §2):

* configuration: the body origin's position ``p`` (m, earth), its attitude ``quat`` (unit
  quaternion ``[w, x, y, z]``, body to earth; :mod:`.rotation`) and the joint angles ``q`` (n,);
* generalised velocity ``nu = [w, v, dq]`` (6 + n): the body's angular velocity ``w`` (rad/s) and
  its origin's linear velocity ``v`` (m/s), both in body axes (the body's spatial velocity,
  angular part first as in Featherstone's notation), then the joint rates;
* generalised force ``u = [n, f, tau]``: the moment ``n`` (N m, about the body origin) and the
  force ``f`` (N) applied to the body, in body axes, then the joint torques (N m).

The arm is the paper's, generalised to n links: joint frame 0 sits at ``mount`` (body coords)
with ``R_B0`` (:mod:`.kinematics`: z0 along body -y), every joint turns about its frame's z, link
i runs along its frame's x for ``l_i``, its centre of mass ``lc_i`` along it, its inertia
``inertia_i`` about that centre in link axes; a payload of mass ``payload_mass`` (and rotational
inertia ``payload_inertia``) sits at the last link's end.

Two routes give the equations of motion ``H(q) dnu + h(quat, q, nu) = u``:

* :func:`mass_matrix` (the composite-rigid-body algorithm) and :func:`inverse_dynamics` (the
  recursive Newton-Euler algorithm with a floating base; ``h`` is it at ``dnu = 0``), the fast
  path: a few 3x3 products per link and an unrolled Cholesky solve;
* :func:`energy_route`: ``H`` as the Hessian of the kinetic energy in ``nu``, ``h`` from
  Hamel's equations (the Euler-Lagrange equations in the body's quasi-velocities) by autodiff of
  the kinetic and potential energies, built on point velocities alone; the check of the first.

All functions act on one robot state (unbatched); batch with ``jax.vmap``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .kinematics import R_B0, rot_z, skew
from .rotation import dexp_inv, quat_exp, quat_integrate, quat_to_rotation

__all__ = [
    "FreeBody",
    "Chain",
    "FreeFlyer",
    "Rotors",
    "FreeState",
    "mass_matrix",
    "inverse_dynamics",
    "bias",
    "forward_dynamics",
    "chol_solve",
    "energy_route",
    "kinetic_energy",
    "potential_energy",
    "momentum",
    "centre_of_mass",
    "first_moment",
    "total_mass",
    "joint_frames",
    "tip_position",
    "arm_points",
    "Terms",
    "terms",
    "accelerations",
    "rk4_step",
]


class FreeBody(eqx.Module):
    """The flying body: ``mass`` (kg), ``inertia`` (3, 3) about its centre of mass in body
    axes (kg m^2), ``com`` (3,) its centre of mass in body coordinates (m)."""

    mass: Float[Array, ""]
    inertia: Float[Array, "3 3"]
    com: Float[Array, 3]


class Chain(eqx.Module):
    """The arm as a planar chain of n links on the body (module docstring). ``m, l, lc`` (n,)
    in kg, m, m; ``inertia`` (n, 3, 3) kg m^2 about each link's centre of mass, link axes;
    ``payload_mass`` kg and ``payload_inertia`` (3, 3) kg m^2 at the last link's end;
    ``mount`` (3,) m, body coordinates."""

    m: Float[Array, " n"]
    l: Float[Array, " n"]
    lc: Float[Array, " n"]
    inertia: Float[Array, "n 3 3"]
    payload_mass: Float[Array, ""]
    payload_inertia: Float[Array, "3 3"]
    mount: Float[Array, 3]

    @property
    def n(self) -> int:
        """The number of links (static: the shape of ``m``)."""
        return self.m.shape[0]


class FreeFlyer(eqx.Module):
    """Body, arm and gravity ``g`` (m/s^2, along earth -z)."""

    body: FreeBody
    chain: Chain
    g: Float[Array, ""]

    @property
    def n_dof(self) -> int:
        """6 + n: the length of ``nu`` and ``u``."""
        return 6 + self.chain.n


class Rotors(eqx.Module):
    """Rotor layout: ``positions`` (k, 3) m in body coordinates, ``spin`` (k,) +1 or -1,
    ``yaw_coefficient`` (m). Rotor j pushes with its thrust ``f_j`` along body z at its
    position and turns the body about body z with ``spin_j * yaw_coefficient * f_j``."""

    positions: Float[Array, "k 3"]
    spin: Float[Array, " k"]
    yaw_coefficient: Float[Array, ""]

    def wrench_matrix(self) -> Float[Array, "6 k"]:
        """Columns: the body-axes wrench ``[n, f]`` (about the body origin) of a unit thrust."""
        r = self.positions
        z = jnp.zeros_like(r[:, 0])
        o = jnp.ones_like(z)
        # r x e_z = (r_y, -r_x, 0)
        n = jnp.stack([r[:, 1], -r[:, 0], self.spin * self.yaw_coefficient])
        return jnp.concatenate([n, jnp.stack([z, z, o])], axis=0)

    def wrench(self, thrust) -> Float[Array, 6]:
        """The body-axes wrench ``[n, f]`` (N m, N) of thrusts ``thrust`` (k,), N."""
        return self.wrench_matrix() @ thrust

    def scalar_wrench(self, thrust) -> tuple:
        """:meth:`wrench` on scalars: ``thrust`` a k-tuple; ``(n, f)``, two 3-tuples (``f``
        along body z only: its x and y are the literal 0)."""
        r, spin, c = self.positions, self.spin, self.yaw_coefficient
        k = r.shape[0]
        n = (
            sum(r[j, 1] * thrust[j] for j in range(k)),
            -sum(r[j, 0] * thrust[j] for j in range(k)),
            c * sum(spin[j] * thrust[j] for j in range(k)),
        )
        return n, (0.0, 0.0, sum(thrust[j] for j in range(k)))


class FreeState(NamedTuple):
    """One state of the free-flying robot, MuJoCo's free-joint coordinates: ``p`` (3,) m and
    ``v`` (3,) m/s the body origin's position and velocity in the earth frame, ``quat`` (4,)
    its attitude, ``w`` (3,) rad/s its angular velocity in body axes, ``q, dq`` (n,) the
    joints."""

    p: Float[Array, 3]
    quat: Float[Array, 4]
    v: Float[Array, 3]
    w: Float[Array, 3]
    q: Float[Array, " n"]
    dq: Float[Array, " n"]


# --------------------------------------------------------------------------- spatial algebra
# A motion (w, v) or force (n, f) is a pair of 3-vectors in one frame's axes about its origin; a
# rigid body's inertia is (m, h, I): mass, first moment m c and rotational inertia about the
# frame's origin. A joint transform is (E, r): E turns parent axes into child axes, r is the
# child's origin in parent coordinates.
def _about_origin(m, c, I_c):
    """(m, h, I_o) of a body of mass m with centre c and inertia I_c about it."""
    S = skew(c)
    return m, m * c, I_c - m * (S @ S)


def _apply_inertia(inertia, w, v):
    m, h, I = inertia
    return I @ w + jnp.cross(h, v), m * v - jnp.cross(h, w)


def _inertia_to_parent(inertia, E, r):
    m, h, I = inertia
    hp = E.T @ h
    Ir = E.T @ I @ E
    Sr, Sh = skew(r), skew(hp)
    return m, hp + m * r, Ir - Sr @ Sh - Sh @ Sr - m * (Sr @ Sr)


def _add_inertia(a, b):
    return a[0] + b[0], a[1] + b[1], a[2] + b[2]


def _force_to_parent(n, f, E, r):
    fp = E.T @ f
    return E.T @ n + jnp.cross(r, fp), fp


def joint_frames(chain: Chain, q):
    """Each joint's transform ``(E, r)`` from its parent (the body for joint 1, link i-1 for
    joint i): ``E`` (3, 3) turns parent axes into link axes, ``r`` (3,) is the joint in parent
    coordinates (m)."""
    dtype = jnp.result_type(q)
    out = []
    for i in range(chain.n):
        Rz = rot_z(q[i])
        if i == 0:
            out.append(((jnp.asarray(R_B0, dtype) @ Rz).T, chain.mount))
        else:
            z = jnp.zeros_like(chain.l[i - 1])
            out.append((Rz.T, jnp.stack([chain.l[i - 1], z, z])))
    return out


def _link_inertias(chain: Chain):
    """(m, h, I) of each link about its joint in link axes, the payload on the last."""
    out = []
    for i in range(chain.n):
        z = jnp.zeros_like(chain.lc[i])
        inertia = _about_origin(chain.m[i], jnp.stack([chain.lc[i], z, z]), chain.inertia[i])
        if i == chain.n - 1:
            tip = jnp.stack([chain.l[i], z, z])
            inertia = _add_inertia(
                inertia, _about_origin(chain.payload_mass, tip, chain.payload_inertia)
            )
        out.append(inertia)
    return out


def _body_inertia(body: FreeBody):
    return _about_origin(body.mass, body.com, body.inertia)


# --------------------------------------------------------------------------- the algorithms
def inverse_dynamics(robot: FreeFlyer, R, q, nu, dnu, tip_wrench=None, gravity=True):
    """The generalised force ``u`` (6 + n) that gives ``dnu`` (recursive Newton-Euler).

    ``R`` (3, 3) is the body's attitude (body to earth), ``q`` (n,) rad, ``nu`` and ``dnu``
    (6 + n,) as the module docstring. ``tip_wrench`` (6,): a force (N) and moment (N m) in
    the earth frame applied to the end effector by its surroundings (None: none). Gravity
    enters as the body's fictitious upward acceleration (Featherstone).
    """
    chain = robot.chain
    n = chain.n
    dtype = jnp.result_type(nu)
    ez = jnp.asarray([0.0, 0.0, 1.0], dtype)
    frames = joint_frames(chain, q)
    links = _link_inertias(chain)
    w0, v0 = nu[0:3], nu[3:6]
    aw0, av0 = dnu[0:3], dnu[3:6]
    if gravity:
        av0 = av0 + robot.g * R[2, :]  # minus gravity in body axes: R^T (0, 0, g)
    body = _body_inertia(robot.body)

    def net(inertia, w, v, aw, av):
        hw, hv = _apply_inertia(inertia, w, v)
        fw, fv = _apply_inertia(inertia, aw, av)
        # + V x* (I V): (w x hw + v x hv, w x hv)
        return fw + jnp.cross(w, hw) + jnp.cross(v, hv), fv + jnp.cross(w, hv)

    # Forward: each link's velocity and acceleration in its own axes.
    vel, acc = [(w0, v0)], [(aw0, av0)]
    for i in range(n):
        E, r = frames[i]
        (wp, vp), (awp, avp) = vel[-1], acc[-1]
        s_dq = ez * nu[6 + i]
        w = E @ wp + s_dq
        v = E @ (vp - jnp.cross(r, wp))
        # a_i = X a_parent + S ddq + V_i x (S dq)
        aw = E @ awp + ez * dnu[6 + i] + jnp.cross(w, s_dq)
        av = E @ (avp - jnp.cross(r, awp)) + jnp.cross(v, s_dq)
        vel.append((w, v))
        acc.append((aw, av))
    forces = [net(body, *vel[0], *acc[0])]
    for i in range(n):
        forces.append(net(links[i], *vel[i + 1], *acc[i + 1]))
    if tip_wrench is not None:
        # The tip's orientation in the earth frame, and the wrench about link n's origin.
        Rn = R @ jnp.asarray(R_B0, dtype)
        for i in range(n):
            Rn = Rn @ rot_z(q[i])
        f_l = Rn.T @ tip_wrench[0:3]
        zero = jnp.zeros_like(chain.l[n - 1])
        n_l = Rn.T @ tip_wrench[3:6] + jnp.cross(jnp.stack([chain.l[n - 1], zero, zero]), f_l)
        fn, ff = forces[n]
        forces[n] = (fn - n_l, ff - f_l)
    # Backward: each joint's torque, each link's force passed to its parent.
    tau = [None] * n
    for i in reversed(range(n)):
        fn, ff = forces[i + 1]
        tau[i] = fn[2]
        E, r = frames[i]
        pn, pf = _force_to_parent(fn, ff, E, r)
        forces[i] = (forces[i][0] + pn, forces[i][1] + pf)
    return jnp.concatenate([forces[0][0], forces[0][1], jnp.stack(tau)])


def mass_matrix(robot: FreeFlyer, q) -> Float[Array, "N N"]:
    """The joint-space inertia ``H(q)`` (6 + n, 6 + n) for ``nu = [w, v, dq]`` (the
    composite-rigid-body algorithm). In body-axes velocities it depends on the joints alone."""
    chain = robot.chain
    n = chain.n
    dtype = jnp.result_type(q)
    ez = jnp.asarray([0.0, 0.0, 1.0], dtype)
    frames = joint_frames(chain, q)
    comp = _link_inertias(chain)
    # Composite inertias, leaf to root; comp_body: the whole robot about the body origin.
    for i in reversed(range(1, n)):
        comp[i - 1] = _add_inertia(comp[i - 1], _inertia_to_parent(comp[i], *frames[i]))
    comp_body = _add_inertia(_body_inertia(robot.body), _inertia_to_parent(comp[0], *frames[0]))
    m, h, I = comp_body
    Sh = skew(h)
    top = jnp.concatenate(
        [jnp.concatenate([I, Sh], axis=1), jnp.concatenate([-Sh, m * jnp.eye(3, dtype=dtype)], 1)]
    )
    cols = []
    Hjj = [[None] * n for _ in range(n)]
    for i in range(n):
        # F = I^c_i S_i, then carried to each ancestor's axes.
        mi, hi, Ii = comp[i]
        fn, ff = Ii @ ez, -jnp.cross(hi, ez)
        Hjj[i][i] = fn[2]
        for j in reversed(range(i)):
            fn, ff = _force_to_parent(fn, ff, *frames[j + 1])
            Hjj[i][j] = Hjj[j][i] = fn[2]
        fn, ff = _force_to_parent(fn, ff, *frames[0])
        cols.append(jnp.concatenate([fn, ff]))
    B = jnp.stack(cols, axis=1)  # (6, n): the body-joint coupling
    Hq = jnp.stack([jnp.stack(r) for r in Hjj])
    return jnp.concatenate(
        [jnp.concatenate([top, B], axis=1), jnp.concatenate([B.T, Hq], axis=1)], axis=0
    )


def bias(robot: FreeFlyer, R, q, nu, tip_wrench=None):
    """``h`` (6 + n): gravity, Coriolis and centrifugal terms (and the tip wrench's share), so
    that ``H dnu + h = u``."""
    return inverse_dynamics(robot, R, q, nu, jnp.zeros_like(nu), tip_wrench)


def chol_solve(H, b):
    """Solve ``H x = b`` for a symmetric positive definite ``H`` (N, N) by a Cholesky
    factorisation unrolled over the static size N: scalar operations that XLA fuses (a
    LAPACK call per lane would not), differentiable as any JAX code."""
    N = H.shape[0]
    L = [[None] * N for _ in range(N)]
    for j in range(N):
        s = H[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        d = jnp.sqrt(s)
        L[j][j] = d
        inv = 1.0 / d
        for i in range(j + 1, N):
            s = H[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * inv
    y = [None] * N
    for i in range(N):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s / L[i][i]
    x = [None] * N
    for i in reversed(range(N)):
        s = y[i]
        for k in range(i + 1, N):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return jnp.stack(x)


def forward_dynamics(robot: FreeFlyer, R, q, nu, u, tip_wrench=None):
    """``dnu = H^-1 (u - h)`` (6 + n): the body's angular and linear acceleration in body axes
    (the time derivatives of ``nu``'s body-axes coordinates) and the joint accelerations."""
    return chol_solve(mass_matrix(robot, q), u - bias(robot, R, q, nu, tip_wrench))


# --------------------------------------------------------------------------- energies
def _points(chain: Chain, q, joints: list | None = None):
    """Each link's centre (body coords), each link's rotation from body axes, the tip; each
    joint after the mount is appended to ``joints`` if given."""
    dtype = jnp.result_type(q)
    RB = jnp.asarray(R_B0, dtype)
    angle = jnp.cumsum(q)
    joint = chain.mount
    centres, rots = [], []
    for i in range(chain.n):
        c, s = jnp.cos(angle[i]), jnp.sin(angle[i])
        u = RB @ jnp.stack([c, s, jnp.zeros_like(c)])
        centres.append(joint + chain.lc[i] * u)
        rots.append(RB @ rot_z(angle[i]))
        joint = joint + chain.l[i] * u
        if joints is not None:
            joints.append(joint)
    return centres, rots, joint


def arm_points(chain: Chain, q) -> Float[Array, "n1 3"]:
    """The arm's mount, each later joint and its tip (n + 1, 3), body coordinates (m)."""
    pts = [chain.mount]
    _points(chain, q, pts)
    return jnp.stack(pts)


def tip_position(chain: Chain, q):
    """The end effector (the last link's end) in body coordinates (m)."""
    return _points(chain, q)[2]


def kinetic_energy(robot: FreeFlyer, q, nu):
    """Kinetic energy (J) summed over body, links and payload from their points' velocities
    (independent of the algorithms above)."""
    chain = robot.chain
    w, v, dq = nu[0:3], nu[3:6], nu[6:]
    b = robot.body
    vc = v + jnp.cross(w, b.com)
    K = 0.5 * b.mass * (vc @ vc) + 0.5 * w @ (b.inertia @ w)
    (centres, rots, tip), (dcentres, _, dtip) = jax.jvp(lambda qq: _points(chain, qq), (q,), (dq,))
    axis = jnp.asarray(R_B0, jnp.result_type(q))[:, 2]
    rate = jnp.cumsum(dq)
    for i in range(chain.n):
        vi = v + jnp.cross(w, centres[i]) + dcentres[i]
        wi = rots[i].T @ (w + axis * rate[i])
        K = K + 0.5 * chain.m[i] * (vi @ vi) + 0.5 * wi @ (chain.inertia[i] @ wi)
    vt = v + jnp.cross(w, tip) + dtip
    wt = rots[-1].T @ (w + axis * rate[-1])
    return K + 0.5 * chain.payload_mass * (vt @ vt) + 0.5 * wt @ (chain.payload_inertia @ wt)


def potential_energy(robot: FreeFlyer, p, R, q):
    """Gravitational potential energy (J), zero at the earth origin's height."""
    chain = robot.chain
    centres, _, tip = _points(chain, q)
    U = robot.body.mass * (p + R @ robot.body.com)[2]
    for i in range(chain.n):
        U = U + chain.m[i] * (p + R @ centres[i])[2]
    return robot.g * (U + chain.payload_mass * (p + R @ tip)[2])


def first_moment(robot: FreeFlyer, q):
    """The whole robot's first moment of mass about the body origin, body axes (kg m, (3,))."""
    chain = robot.chain
    centres, _, tip = _points(chain, q)
    first = robot.body.mass * robot.body.com + chain.payload_mass * tip
    for i in range(chain.n):
        first = first + chain.m[i] * centres[i]
    return first


def total_mass(robot: FreeFlyer):
    """The whole robot's mass (kg): body, links and payload."""
    return robot.body.mass + jnp.sum(robot.chain.m) + robot.chain.payload_mass


def centre_of_mass(robot: FreeFlyer, p, R, q):
    """The whole robot's centre of mass (m, earth frame) and its total mass (kg)."""
    mass = total_mass(robot)
    return p + R @ (first_moment(robot, q) / mass), mass


def momentum(robot: FreeFlyer, p, R, q, nu):
    """The system's linear momentum (kg m/s) and angular momentum about the earth origin
    (kg m^2/s), both in the earth frame: the body-axes momentum ``dK/dnu`` turned and moved."""
    P = jax.grad(lambda n_: kinetic_energy(robot, q, n_))(nu)
    lin = R @ P[3:6]
    return lin, R @ P[0:3] + jnp.cross(p, lin)


def energy_route(robot: FreeFlyer, p, R, q, nu):
    """``(H, h)`` from the energies alone: ``H = d^2 K / d nu^2`` and, from Hamel's equations,
    ``h = dP/dq dq + [w x P_w + v x P_v, w x P_v, -dK/dq] + dU`` with ``P = dK/dnu`` and ``dU``
    the potential's derivative along a body rotation, a body-axes translation and the joints."""
    dq = nu[6:]
    grad_nu = jax.grad(kinetic_energy, argnums=2)
    P = grad_nu(robot, q, nu)
    H = jax.jacfwd(grad_nu, argnums=2)(robot, q, nu)
    _, dP = jax.jvp(lambda qq: grad_nu(robot, qq, nu), (q,), (dq,))
    dK_dq = jax.grad(kinetic_energy, argnums=1)(robot, q, nu)
    w, v = nu[0:3], nu[3:6]
    Pw, Pv = P[0:3], P[3:6]
    gyro = jnp.concatenate([jnp.cross(w, Pw) + jnp.cross(v, Pv), jnp.cross(w, Pv), -dK_dq])

    def U(eps):
        Rr = R @ quat_to_rotation(quat_exp(eps[0:3]))
        return potential_energy(robot, p + R @ eps[3:6], Rr, q + eps[6:])

    dU = jax.grad(U)(jnp.zeros_like(nu))
    return H, dP + gyro + dU


# --------------------------------------------------------------------------- time stepping
class Terms(NamedTuple):
    """The dynamics' terms at one state: ``R`` (3, 3), ``nu`` (6 + n), ``H`` and ``h``."""

    R: Array
    nu: Array
    H: Array
    h: Array


def terms(robot: FreeFlyer, state: FreeState, tip_wrench=None) -> Terms:
    """:class:`Terms` of ``state``: what both the dynamics and a model-based flight controller
    need, computed once."""
    R = quat_to_rotation(state.quat)
    nu = jnp.concatenate([state.w, R.T @ state.v, state.dq])
    return Terms(R, nu, mass_matrix(robot, state.q), bias(robot, R, state.q, nu, tip_wrench))


def accelerations(robot: FreeFlyer, state: FreeState, u, tip_wrench=None, at: Terms | None = None):
    """``(dv, dw, ddq)``: the body origin's acceleration in the earth frame (m/s^2), the body
    axes' angular acceleration (rad/s^2) and the joints' (rad/s^2) under ``u`` (6 + n); ``at``
    the state's :class:`Terms` when they are known already."""
    at = terms(robot, state, tip_wrench) if at is None else at
    dnu = chol_solve(at.H, u - at.h)
    return at.R @ (dnu[3:6] + jnp.cross(state.w, at.nu[3:6])), dnu[0:3], dnu[6:]


_RK4_A = (0.5, 0.5, 1.0)
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)


class _Stages(NamedTuple):
    """The stage loop's carry: the next stage's state and auxiliaries, its attitude offset
    ``theta`` (3,) rad, and the weighted sums so far of the rates ``(v, dtheta, dq)``, the
    accelerations ``(dv, dw, ddq)`` and the auxiliaries' rates."""

    x: FreeState
    z: Any
    theta: Array
    d_rates: tuple
    d_accs: tuple
    d_aux: Any


def rk4_step(accel, state: FreeState, h, lie: bool = True, aux=None):
    """One classical Runge-Kutta step of length ``h`` (s) on the robot's manifold.

    ``accel(state) -> (dv, dw, ddq)`` (e.g. :func:`accelerations` with the inputs held). Each
    stage's attitude is the step's first one turned by a rotation vector ``theta`` (body axes),
    so every attitude is a unit quaternion (renormalised each step: the norm stays within a
    few roundings of 1). ``lie=True`` advances ``theta`` by ``dexp_inv(theta, w)`` (the
    Runge-Kutta-Munthe-Kaas method: fourth order in the attitude too); ``lie=False`` by ``w``
    itself (second order in the attitude of a body whose rotation axis moves).

    ``aux``: a PyTree of states in a vector space that move with the robot (a controller's
    integrals, the rotors' lags); then ``accel(state, aux, s) -> ((dv, dw, ddq), daux)`` with
    ``s`` the stage's time since the step's start (0, h/2, h/2, h), and the step returns
    ``(state, aux)``.
    """
    x0 = state
    dtype = jnp.result_type(x0.v)
    a_next = jnp.asarray(_RK4_A + (0.0,), dtype) * h
    b = jnp.asarray(_RK4_B, dtype) * h
    c = jnp.asarray((0.0,) + _RK4_A, dtype) * h
    with_aux = aux is not None
    z0 = aux if with_aux else ()
    add = lambda t, s, k: jax.tree_util.tree_map(lambda a, d: a + s * d, t, k)  # noqa: E731

    # The four stages as one loop, so that the program holds the dynamics once (a quarter of
    # the compile time of the unrolled stages).
    def stage(carry, coef):
        x, z, theta, d_rates, d_accs, d_aux = carry
        a, bi, ci = coef
        if with_aux:
            (dv, dw, ddq), dz = accel(x, z, ci)
        else:
            (dv, dw, ddq), dz = accel(x), ()
        dth = dexp_inv(theta, x.w) if lie else x.w
        d_rates = (d_rates[0] + bi * x.v, d_rates[1] + bi * dth, d_rates[2] + bi * x.dq)
        d_accs = (d_accs[0] + bi * dv, d_accs[1] + bi * dw, d_accs[2] + bi * ddq)
        d_aux = add(d_aux, bi, dz)
        theta = a * dth
        x = FreeState(
            p=x0.p + a * x.v,
            quat=quat_integrate(x0.quat, theta),
            v=x0.v + a * dv,
            w=x0.w + a * dw,
            q=x0.q + a * x.dq,
            dq=x0.dq + a * ddq,
        )
        return _Stages(x, add(z0, a, dz), theta, d_rates, d_accs, d_aux), None

    zero = (jnp.zeros_like(x0.v), jnp.zeros_like(x0.w), jnp.zeros_like(x0.dq))
    zero_aux = jax.tree_util.tree_map(jnp.zeros_like, z0)
    init = _Stages(x0, z0, jnp.zeros_like(x0.w), zero, zero, zero_aux)
    out, _ = jax.lax.scan(stage, init, (a_next, b, c))
    (dp, dth, dqq), (dv, dw, ddq), dz = out.d_rates, out.d_accs, out.d_aux
    x1 = FreeState(
        p=x0.p + dp,
        quat=quat_integrate(x0.quat, dth),
        v=x0.v + dv,
        w=x0.w + dw,
        q=x0.q + dqq,
        dq=x0.dq + ddq,
    )
    return (x1, add(z0, 1.0, dz)) if with_aux else x1
