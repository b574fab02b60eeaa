"""Plant parameters: the physical two-link arm and the lumped plant (docs/paper.md, §3.2, §7).

Both plants are PyTrees (``eqx.Module``) whose array leaves may be traced, so a sweep can vary
any of them without recompiling. Both share :class:`AbstractPlant`: the fixed-base closed form of
either is the lumped form with parameters ``p = [p1..p5]`` (docs/paper.md §7.2 reconstruction)::

    M = [[p1 + p2 + 2 p3 c2, p2 + p3 c2], [p2 + p3 c2, p2]]
    C = [[-p3 s2 dq2, -p3 s2 (dq1 + dq2)], [p3 s2 dq1, 0]]
    G = g [p4 c1 + p5 c12, p5 c12]

Units: kg, m, kg m^2, m/s^2; p1..p3 in kg m^2, p4, p5 in kg m.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import ParameterError

__all__ = [
    "TABLE2",
    "LUMPED_P_RULE",
    "LC_RULE",
    "lumped_p_ok",
    "lc_ok",
    "bar_inertia_diag",
    "AbstractPlant",
    "PhysicalArm",
    "LumpedArm",
    "bar_inertia",
    "physical_arm",
    "lumped_arm",
    "lumped_from_physical",
    "AbstractArmParameters",
]


def _concrete(x) -> np.ndarray | None:
    """The value of ``x`` as NumPy, or None while it is traced (checks then run elsewhere)."""
    if isinstance(x, jax.core.Tracer):
        return None
    try:
        return np.asarray(x, dtype=float)
    except Exception:  # noqa: BLE001 - abstract values, object leaves
        return None


def _check(field: str, x, shape: tuple, *, positive=False, nonneg=False) -> None:
    v = _concrete(x)
    if v is None:
        return
    if v.shape != shape:
        raise ParameterError(field, f"shape {shape}", f"shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ParameterError(field, "finite values", v.tolist())
    if positive and not np.all(v > 0):
        raise ParameterError(field, "values > 0", v.tolist())
    if nonneg and not np.all(v >= 0):
        raise ParameterError(field, "values >= 0", v.tolist())


def _check_inertia(field: str, x, shape: tuple) -> None:
    v = _concrete(x)
    if v is None:
        return
    _check(field, x, shape)
    mats = v.reshape((-1, 3, 3))
    for k, mat in enumerate(mats):
        if not np.allclose(mat, mat.T, rtol=1e-9, atol=1e-12):
            raise ParameterError(f"{field}[{k}]" if len(mats) > 1 else field, "a symmetric 3x3")
        if np.min(np.linalg.eigvalsh(mat)) < -1e-12:
            raise ParameterError(
                f"{field}[{k}]" if len(mats) > 1 else field, "positive semi-definite"
            )


#: Table 2's arm (docs/paper.md §3.2), per link: mass kg, length, width and height m (the centre of
#: mass at mid-length). The one statement of those values: the presets, the physical plant's
#: defaults and the configuration read it.
TABLE2 = {"m": 1.0, "l": 1.0, "w": 0.2, "h": 0.3}
#: What makes a lumped ``p`` a plant: M positive definite for every q2 (``lumped_p_ok``).
LUMPED_P_RULE = "p1 > 0, p2 > 0 and p1*p2 > p3^2 (M positive definite for every q2)"
#: Where a link's centre of mass may lie (``lc_ok``).
LC_RULE = "0 < lc <= l (centre of mass on the link)"


def lumped_p_ok(p):
    """Whether lumped ``p`` (..., 5) satisfies :data:`LUMPED_P_RULE` (NumPy, per leading index)."""
    p = np.asarray(p, dtype=float)
    return (p[..., 0] > 0) & (p[..., 1] > 0) & (p[..., 0] * p[..., 1] > p[..., 2] ** 2)


def lc_ok(lc, l) -> bool:
    """Whether every ``lc <= l`` (:data:`LC_RULE`; ``lc > 0`` is each value's own bound)."""
    return not np.any(np.asarray(lc) > np.asarray(l))


def bar_inertia_diag(m, l, w, h):
    """The principal moments of a solid bar about its centre of mass (Eq. 53), kg m^2: about its
    long axis, across, and about the joint axis; scalars in, scalars out (NumPy or JAX)."""
    k = m / 12.0
    return k * (w**2 + h**2), k * (l**2 + h**2), k * (l**2 + w**2)


def bar_inertia(m, l, w, h):
    """Inertia of a homogeneous bar about its centre (Eq. 53), in its own frame.

    Length ``l`` along x, width ``w`` along y, height ``h`` along z:
    ``I = m/12 diag(w^2 + h^2, l^2 + h^2, l^2 + w^2)``. Scalars in, shape (3, 3) out, kg m^2.
    """
    return jnp.diag(jnp.stack(bar_inertia_diag(m, l, w, h)))


class AbstractArmParameters(eqx.Module):
    """What the fixed-base dynamics read (:func:`~ara_jax.model.dynamics.mcg_scalars`): the
    lumped parameters, gravity and the link lengths. Plants offer it, and so does the time
    loop's scalar form of a plant (``ara_jax.sim.closed_loop.PreparedPlant``)."""

    @abc.abstractmethod
    def lumped_p(self) -> Float[Array, 5]:
        """Lumped parameters ``p`` of the fixed-base closed form, payload included."""

    @property
    @abc.abstractmethod
    def gravity(self) -> Float[Array, ""]:
        """Gravitational acceleration g, m/s^2."""

    @property
    @abc.abstractmethod
    def lengths(self) -> Float[Array, 2]:
        """Link lengths a1, a2 (m): kinematics of the end effector and the payload."""


class AbstractPlant(AbstractArmParameters):
    """What every plant model offers: its lumped fixed-base parameters (as
    :class:`AbstractArmParameters`), a scaled copy and a copy without its payload."""

    @abc.abstractmethod
    def scaled(self, s) -> AbstractPlant:
        """The plant with every mass-like parameter times ``s`` (so M, C and G scale by ``s``)."""

    @abc.abstractmethod
    def without_payload(self) -> AbstractPlant:
        """The same plant without its payload (what a controller that does not know it models)."""


class PhysicalArm(AbstractPlant):
    """A two-link arm of rigid bars (Table 2), with an optional payload at the end effector.

    Fields (all arrays, shapes given): ``m`` (2,) kg; ``l`` (2,) m link lengths (DH a_i); ``lc``
    (2,) m, joint-to-centre-of-mass distances (default l/2); ``inertia`` (2, 3, 3) kg m^2 about each
    link's centre of mass in its link frame (default the bar formula, Eq. 53); ``payload_mass`` ()
    kg, a point mass at the end effector; ``payload_inertia`` (3, 3) kg m^2 in link 2's frame;
    ``g`` () m/s^2; ``mount`` (3,) m, the arm base's offset in body coordinates. ``w`` and ``h``
    (2,) m are kept for reference (they define the default inertia).
    """

    m: Float[Array, 2]
    l: Float[Array, 2]
    w: Float[Array, 2]
    h: Float[Array, 2]
    lc: Float[Array, 2]
    inertia: Float[Array, "2 3 3"]
    payload_mass: Float[Array, ""]
    payload_inertia: Float[Array, "3 3"]
    g: Float[Array, ""]
    mount: Float[Array, 3]

    def __check_init__(self):
        _check("plant.m", self.m, (2,), positive=True)
        _check("plant.l", self.l, (2,), positive=True)
        _check("plant.w", self.w, (2,), positive=True)
        _check("plant.h", self.h, (2,), positive=True)
        _check("plant.lc", self.lc, (2,), positive=True)
        lc, l = _concrete(self.lc), _concrete(self.l)
        if lc is not None and l is not None and lc.shape == l.shape and not lc_ok(lc, l):
            raise ParameterError("plant.lc", LC_RULE, lc.tolist())
        _check_inertia("plant.inertia", self.inertia, (2, 3, 3))
        _check("plant.payload_mass", self.payload_mass, (), nonneg=True)
        _check_inertia("plant.payload_inertia", self.payload_inertia, (3, 3))
        _check("plant.g", self.g, (), nonneg=True)
        _check("plant.mount", self.mount, (3,))

    @property
    def gravity(self):
        return self.g

    @property
    def lengths(self):
        return self.l

    def lumped_p(self):
        return lumped_from_physical(self)

    def scaled(self, s):
        return eqx.tree_at(
            lambda a: (a.m, a.inertia, a.payload_mass, a.payload_inertia),
            self,
            (self.m * s, self.inertia * s, self.payload_mass * s, self.payload_inertia * s),
        )

    def without_payload(self):
        return eqx.tree_at(
            lambda a: (a.payload_mass, a.payload_inertia),
            self,
            (self.payload_mass * 0.0, self.payload_inertia * 0.0),
        )


class LumpedArm(AbstractPlant):
    """The lumped two-link plant of section 7.2, ``p = [p1..p5]`` (docs/paper.md reconstruction).

    ``p`` (5,): p1, p2, p3 in kg m^2, p4, p5 in kg m (so G = g [p4 c1 + p5 c12, p5 c12]);
    ``l`` (2,) m, link lengths used for a payload and the end-effector Jacobian (default Table 2's);
    ``payload_mass`` () kg at the end effector, ``payload_izz`` () kg m^2 its inertia about the
    joint axis; ``g`` () m/s^2. M is positive definite for every q2 iff p1 > 0, p2 > 0 and
    p1 p2 > p3^2.
    """

    p: Float[Array, 5]
    l: Float[Array, 2]
    payload_mass: Float[Array, ""]
    payload_izz: Float[Array, ""]
    g: Float[Array, ""]

    def __check_init__(self):
        _check("plant.p", self.p, (5,))
        p = _concrete(self.p)
        if p is not None and p.shape == (5,):
            if not lumped_p_ok(p):
                raise ParameterError("plant.p", LUMPED_P_RULE, p.tolist())
        _check("plant.l", self.l, (2,), positive=True)
        _check("plant.payload_mass", self.payload_mass, (), nonneg=True)
        _check("plant.payload_izz", self.payload_izz, (), nonneg=True)
        _check("plant.g", self.g, (), nonneg=True)

    @property
    def gravity(self):
        return self.g

    @property
    def lengths(self):
        return self.l

    def lumped_p(self):
        a1, a2 = self.l[0], self.l[1]
        mp = self.payload_mass
        dp = mp * jnp.stack([a1**2, a2**2, a1 * a2, a1, a2])
        z = jnp.zeros_like(self.payload_izz)
        return self.p + dp + jnp.stack([z, self.payload_izz, z, z, z])

    def scaled(self, s):
        return eqx.tree_at(
            lambda a: (a.p, a.payload_mass, a.payload_izz),
            self,
            (self.p * s, self.payload_mass * s, self.payload_izz * s),
        )

    def without_payload(self):
        return eqx.tree_at(
            lambda a: (a.payload_mass, a.payload_izz),
            self,
            (self.payload_mass * 0.0, self.payload_izz * 0.0),
        )


def lumped_from_physical(arm: PhysicalArm):
    """Map a physical arm (payload included) to the lumped ``p`` of its fixed-base closed form.

    With link 2 plus payload of mass ``m2' = m2 + mp`` and first moment ``s2 = m2 lc2 + mp a2``:
    ``p1 = Izz1 + m1 lc1^2 + m2' a1^2``, ``p2 = Izz2 + m2 lc2^2 + mp a2^2 + Izz_p``,
    ``p3 = a1 s2``, ``p4 = m1 lc1 + m2' a1``, ``p5 = s2``.
    """
    m1, m2 = arm.m[0], arm.m[1]
    a1, a2 = arm.l[0], arm.l[1]
    lc1, lc2 = arm.lc[0], arm.lc[1]
    izz1, izz2 = arm.inertia[0, 2, 2], arm.inertia[1, 2, 2]
    mp = arm.payload_mass
    s2 = m2 * lc2 + mp * a2
    p1 = izz1 + m1 * lc1**2 + (m2 + mp) * a1**2
    p2 = izz2 + m2 * lc2**2 + mp * a2**2 + arm.payload_inertia[2, 2]
    p3 = a1 * s2
    p4 = m1 * lc1 + (m2 + mp) * a1
    return jnp.stack([p1, p2, p3, p4, s2])


def _arr(x, shape, dtype):
    a = jnp.asarray(x, dtype=dtype)
    if a.shape != shape and a.size == 1:
        a = jnp.broadcast_to(a.reshape(()), shape)
    return a


def physical_arm(
    m=(TABLE2["m"],) * 2,
    l=(TABLE2["l"],) * 2,
    w=(TABLE2["w"],) * 2,
    h=(TABLE2["h"],) * 2,
    lc=None,
    inertia=None,
    payload_mass=0.0,
    payload_inertia=None,
    g=9.81,
    mount=(0.0, 0.0, 0.0),
    dtype=None,
) -> PhysicalArm:
    """Build a :class:`PhysicalArm`, filling ``lc = l/2`` and the bar inertia (Eq. 53) if not given.

    Raises :class:`ara_jax.ParameterError` naming the field for a bad value.
    """
    dtype = dtype or jnp.result_type(float)
    m, l, w, h = (_arr(v, (2,), dtype) for v in (m, l, w, h))
    lc = l / 2.0 if lc is None else _arr(lc, (2,), dtype)
    if inertia is None:
        inertia = jnp.stack([bar_inertia(m[i], l[i], w[i], h[i]) for i in range(2)])
    payload_inertia = (
        jnp.zeros((3, 3), dtype) if payload_inertia is None else jnp.asarray(payload_inertia, dtype)
    )
    if payload_inertia.ndim == 1 and payload_inertia.shape == (3,):
        payload_inertia = jnp.diag(payload_inertia)
    return PhysicalArm(
        m=m,
        l=l,
        w=w,
        h=h,
        lc=lc,
        inertia=jnp.asarray(inertia, dtype),
        payload_mass=jnp.asarray(payload_mass, dtype),
        payload_inertia=payload_inertia,
        g=jnp.asarray(g, dtype),
        mount=jnp.asarray(mount, dtype),
    )


def lumped_arm(p, l=(1.0, 1.0), payload_mass=0.0, payload_izz=0.0, g=9.81, dtype=None) -> LumpedArm:
    """Build a :class:`LumpedArm` from ``p = [p1..p5]``; raises ParameterError for a bad ``p``."""
    dtype = dtype or jnp.result_type(float)
    return LumpedArm(
        p=jnp.asarray(p, dtype),
        l=_arr(l, (2,), dtype),
        payload_mass=jnp.asarray(payload_mass, dtype),
        payload_izz=jnp.asarray(payload_izz, dtype),
        g=jnp.asarray(g, dtype),
    )
