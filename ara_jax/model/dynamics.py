"""Equations of motion of the arm (docs/paper.md §3.2, Eqs. 18-25).

``M(q) ddq + C(q, dq) dq + G(q) = tau_in - tau_ext`` (Eq. 25). Two routes give M, C and G:

* :func:`mcg`: the closed form for a fixed, level base (the lumped form of
  :mod:`ara_jax.model.plants`), the fast path for simulation;
* :func:`mcg_lagrangian`: by JAX autodiff of the energies K and U (Eqs. 18-24) built on the
  kinematics: M is the Hessian of K in dq, C comes from the Christoffel symbols of M, G from U.

With a moving base (:class:`~ara_jax.model.base.BaseMotion`), :func:`inverse_dynamics` applies the
Lagrange-d'Alembert equation (Eq. 18) to the time-dependent Lagrangian, which gives the torques
that the base's motion induces on the joints (:func:`base_torques`).

Every function acts on one arm state: ``q, dq, ddq, tau`` shape (2,) (rad, rad/s, rad/s^2, N m).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import kinematics as kin
from .base import BaseMotion, fixed_base
from .disturbance import Disturbance
from .plants import AbstractPlant, LumpedArm, PhysicalArm
from .trig import sincos

__all__ = [
    "mcg",
    "mcg_scalars",
    "mcg_lagrangian",
    "kinetic_energy",
    "potential_energy",
    "energy",
    "bias",
    "inverse_dynamics",
    "forward_dynamics",
    "base_torques",
    "solve2",
    "external_torque",
    "coulomb",
]


# --------------------------------------------------------------------------- closed form
def mcg_scalars(p, g, q1, q2, dq1, dq2):
    """Closed-form fixed-base M, C dq and G as scalars (the hot path of simulation).

    ``p`` is the lumped parameter vector (5,), ``g`` gravity. Returns
    ``(M11, M12, M22, Cdq1, Cdq2, G1, G2)`` and the C matrix entries ``(C11, C12, C21)`` (C22 = 0).
    """
    s2, c2 = sincos(q2)
    c1, c12 = sincos(q1)[1], sincos(q1 + q2)[1]
    p1, p2, p3, p4, p5 = p[0], p[1], p[2], p[3], p[4]
    M11 = p1 + p2 + 2.0 * p3 * c2
    M12 = p2 + p3 * c2
    M22 = p2
    hs = p3 * s2
    C11, C12, C21 = -hs * dq2, -hs * (dq1 + dq2), hs * dq1
    Cdq1 = C11 * dq1 + C12 * dq2
    Cdq2 = C21 * dq1
    G1 = g * (p4 * c1 + p5 * c12)
    G2 = g * p5 * c12
    return (M11, M12, M22, Cdq1, Cdq2, G1, G2), (C11, C12, C21)


def mcg(plant: AbstractPlant, q, dq):
    """Closed-form fixed-base ``(M, C, G)``: shapes (2, 2), (2, 2), (2,).

    ``C`` is the matrix whose product with ``dq`` is the Coriolis and centrifugal torque; it is
    built from the Christoffel symbols of M, so ``dM/dt - 2C`` is skew-symmetric.
    """
    (M11, M12, M22, _, _, G1, G2), (C11, C12, C21) = mcg_scalars(
        plant.lumped_p(), plant.gravity, q[0], q[1], dq[0], dq[1]
    )
    M = jnp.stack([jnp.stack([M11, M12]), jnp.stack([M12, M22])])
    C = jnp.stack([jnp.stack([C11, C12]), jnp.stack([C21, jnp.zeros_like(C11)])])
    G = jnp.stack([G1, G2])
    return M, C, G


def solve2(M11, M12, M22, b1, b2):
    """Solve the symmetric 2x2 system ``[[M11, M12], [M12, M22]] x = b`` in closed form."""
    inv_det = 1.0 / (M11 * M22 - M12 * M12)
    return (M22 * b1 - M12 * b2) * inv_det, (M11 * b2 - M12 * b1) * inv_det


# --------------------------------------------------------------------------- energies
def _base_tuple(base: BaseMotion | None, dtype):
    base = fixed_base(dtype) if base is None else base
    return (base.p, base.dp, base.euler, base.deuler), (
        base.dp,
        base.ddp,
        base.deuler,
        base.ddeuler,
    )


def _physical_kinetic(arm: PhysicalArm, q, dq, b):
    p_b, dp_b, euler, deuler = b
    R = kin.rotation_zyx(euler)
    RB = R @ jnp.asarray(kin.R_B0, R.dtype)
    w_earth = R @ kin.body_angular_velocity(euler, deuler)

    def position(qq, pb, eu, which):
        pc = kin.com_positions(arm.l, arm.lc, qq)
        _, pend = kin.link_end_positions(arm.l, qq)
        p0 = (pc[0], pc[1], pend)[which]
        return kin.to_earth(pb, eu, arm.mount, p0)

    K = 0.0
    masses = (arm.m[0], arm.m[1], arm.payload_mass)
    inertias = (arm.inertia[0], arm.inertia[1], arm.payload_inertia)
    for which in range(3):
        # Velocity of the point (Eqs. 10-12) as the total time derivative of its earth position.
        _, v = jax.jvp(
            lambda qq, pb, eu: position(qq, pb, eu, which),
            (q, p_b, euler),
            (dq, dp_b, deuler),
        )
        angle = q[0] if which == 0 else q[0] + q[1]
        rate = dq[0] if which == 0 else dq[0] + dq[1]
        R_link = RB @ kin.rot_z(angle)
        w = w_earth + RB[:, 2] * rate  # w_i = w + R Jw_i dq (z0 is the joint axis)
        w_link = R_link.T @ w
        K = K + 0.5 * masses[which] * (v @ v) + 0.5 * w_link @ (inertias[which] @ w_link)
    return K


def _physical_potential(arm: PhysicalArm, q, b):
    p_b, _, euler, _ = b
    pc1, pc2 = kin.com_positions(arm.l, arm.lc, q)
    _, pend = kin.link_end_positions(arm.l, q)
    z = [kin.to_earth(p_b, euler, arm.mount, p)[2] for p in (pc1, pc2, pend)]
    return arm.g * (arm.m[0] * z[0] + arm.m[1] * z[1] + arm.payload_mass * z[2])  # Eqs. 23-24


def _lumped_check_base(base):
    if base is not None:
        raise ValueError(
            "base: a moving base needs a physical plant (plant.model = 'physical'); "
            "the lumped plant has no geometry for the floating-base terms"
        )


def kinetic_energy(plant: AbstractPlant, q, dq, base: BaseMotion | None = None):
    """Kinetic energy K (J): translational energy of each mass plus ``1/2 w^T I w`` (Eqs. 21-22)."""
    if isinstance(plant, LumpedArm):
        _lumped_check_base(base)
        (M11, M12, M22, *_), _ = mcg_scalars(plant.lumped_p(), plant.g, q[0], q[1], dq[0], dq[1])
        return 0.5 * (M11 * dq[0] ** 2 + 2.0 * M12 * dq[0] * dq[1] + M22 * dq[1] ** 2)
    b, _ = _base_tuple(base, jnp.result_type(q))
    return _physical_kinetic(plant, q, dq, b)


def potential_energy(plant: AbstractPlant, q, base: BaseMotion | None = None):
    """Gravitational potential energy U (J), zero at the earth origin's height (Eqs. 23-24)."""
    if isinstance(plant, LumpedArm):
        _lumped_check_base(base)
        p = plant.lumped_p()
        return plant.g * (p[3] * jnp.sin(q[0]) + p[4] * jnp.sin(q[0] + q[1]))
    b, _ = _base_tuple(base, jnp.result_type(q))
    return _physical_potential(plant, q, b)


def energy(plant: AbstractPlant, q, dq, base: BaseMotion | None = None):
    """Total energy ``K + U`` (J)."""
    return kinetic_energy(plant, q, dq, base) + potential_energy(plant, q, base)


def _lagrangian_fn(plant: AbstractPlant):
    if isinstance(plant, LumpedArm):

        def L(q, dq, b):
            return kinetic_energy(plant, q, dq) - potential_energy(plant, q)

    else:

        def L(q, dq, b):
            return _physical_kinetic(plant, q, dq, b) - _physical_potential(plant, q, b)

    return L


def mcg_lagrangian(plant: AbstractPlant, q, dq):
    """Fixed-base ``(M, C, G)`` by autodiff of the energies (Eqs. 18-25).

    ``M = d^2 K / d dq^2``; ``C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) dq_i``
    (Christoffel symbols of the first kind); ``G = dU/dq``.
    """
    dtype = jnp.result_type(q)
    b, _ = _base_tuple(None, dtype)
    L = _lagrangian_fn(plant)

    def mass(qq):
        return jax.hessian(L, argnums=1)(qq, dq, b)

    M = mass(q)
    dM = jax.jacfwd(mass)(q)  # dM[k, j, i] = dM_kj / dq_i
    gamma = 0.5 * (dM + jnp.swapaxes(dM, 1, 2) - jnp.transpose(dM, (2, 0, 1)))
    C = jnp.einsum("kji,i->kj", gamma, dq)
    G = jax.grad(lambda qq: -L(qq, jnp.zeros_like(dq), b))(q)
    return M, C, G


def bias(plant: AbstractPlant, q, dq, base: BaseMotion | None = None):
    """Mass matrix and bias ``h`` with ``tau = M ddq + h`` (Lagrange-d'Alembert, Eq. 18).

    ``h = d/dt(dL/d dq) - M ddq - dL/dq``, the explicit time dependence entering through the base's
    prescribed motion. For a fixed base ``h = C dq + G``. Returns ``(M (2, 2), h (2,))``.
    """
    if base is None:
        M, C, G = mcg(plant, q, dq)
        return M, C @ dq + G
    if isinstance(plant, LumpedArm):
        _lumped_check_base(base)
    b, db = _base_tuple(base, jnp.result_type(q))
    L = _lagrangian_fn(plant)
    dL_ddq = jax.grad(L, argnums=1)
    M = jax.jacfwd(dL_ddq, argnums=1)(q, dq, b)
    _, dt_part = jax.jvp(lambda qq, bb: dL_ddq(qq, dq, bb), (q, b), (dq, db))
    dL_dq = jax.grad(L, argnums=0)(q, dq, b)
    return M, dt_part - dL_dq


def inverse_dynamics(plant: AbstractPlant, q, dq, ddq, base: BaseMotion | None = None):
    """Joint torques (N m) that produce ``ddq``; ``base=None`` is a fixed, level base (Eq. 25)."""
    M, h = bias(plant, q, dq, base)
    return M @ ddq + h


def forward_dynamics(plant: AbstractPlant, q, dq, tau, base: BaseMotion | None = None):
    """Joint accelerations ``ddq = M^-1 (tau - h)`` (rad/s^2) under the net joint torque ``tau``.

    ``tau`` is ``tau_in - tau_ext`` of Eq. 25. The 2x2 solve is in closed form.
    """
    M, h = bias(plant, q, dq, base)
    b = tau - h
    x1, x2 = solve2(M[0, 0], M[0, 1], M[1, 1], b[0], b[1])
    return jnp.stack([x1, x2])


def base_torques(plant: AbstractPlant, q, dq, base: BaseMotion):
    """The joint torques (N m) that the base's motion induces: ``h(base) - h(fixed base)``.

    A controller must supply them on top of the fixed-base torques to hold the same motion.
    """
    _, h_base = bias(plant, q, dq, base)
    _, h_fixed = bias(plant, q, dq, None)
    return h_base - h_fixed


# --------------------------------------------------------------------------- external torques
def coulomb(x):
    """``sgn`` with ``sgn(0) = 0`` (section 7), the Coulomb friction's sign."""
    return jnp.sign(x)


def external_torque(
    plant: AbstractPlant,
    q,
    dq,
    coulomb_gain=None,
    viscous=None,
    wrench=None,
    euler=None,
    sign=coulomb,
):
    """``tau_ext = k sgn(dq) + b dq + J_e^T V`` (N m), subtracted from the input torque (Eq. 25).

    ``coulomb_gain`` k and ``viscous`` b are 2-vectors (N m, N m s/rad); ``wrench`` V (6,) is the
    force and moment (earth frame, N and N m) that the end effector exerts on the held object
    (Eqs. 19-20); ``euler`` the body attitude for J_e (default level); ``sign`` the sign function.
    """
    zero = jnp.zeros_like(dq)
    k = zero if coulomb_gain is None else coulomb_gain
    b = zero if viscous is None else viscous
    tau = Disturbance(coulomb=k, viscous=b, wrench=jnp.zeros(6, dq.dtype), sign=sign).friction(dq)
    if wrench is not None:
        tau = tau + kin.end_effector_jacobian(plant.lengths, q, euler).T @ wrench
    return tau
