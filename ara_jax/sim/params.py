"""The scenario's parameters as one typed tree, and the one way to build a scenario from it.

:class:`ScenarioParams` has one ``eqx.Module`` per table of the TOML configuration (docs/
config.md), its fields named as that table's keys: ``params.plant.payload_mass`` is
``plant.payload_mass``, ``params.controller.rbf.centres_M`` is ``controller.rbf.centres_M``.
Numeric values are the leaves, (unbatched) arrays in the units the configuration documents;
structural choices (the controller's kind, a sign's kind, the plant model, whether a table is
present) are static fields or a ``None`` subtree, so that the tree's structure is what a compiled
program is specialised to: two trees of one structure run in one program, whatever their values.

The configuration layer resolves a TOML file into this tree once (``ara_jax.config``) and compiles
each sweep axis or tuned parameter into an :class:`Accessor` on it. The layers that run many
scenarios (``ara_jax.batch``, ``ara_jax.tune``) see only the tree, accessors and arrays: they
set values through accessors and call :func:`build` inside their programs, which derives what
the tables leave implicit (the controller's model from the plant, the physical arm's inertia,
the node mask from the node count) from the traced values.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..control import (
    AdaptiveRBFController,
    ComputedTorqueController,
    PDGravityController,
    RobustController,
    make_sign,
)
from ..control.antiwindup import make_anti_windup
from ..control.basis import GaussianBasis
from ..control.reference import SineReference
from ..model.base import HoverMotion
from ..model.disturbance import Disturbance
from ..model.plants import AbstractPlant, LumpedArm, PhysicalArm, bar_inertia
from .hardware import Actuator, Sensor
from .scenario import Scenario

__all__ = [
    "PlantParams",
    "RBFParams",
    "ControllerParams",
    "DisturbanceParams",
    "BaseParams",
    "InitialParams",
    "ScenarioParams",
    "Accessor",
    "apply_axes",
    "build",
    "build_plant",
    "cast",
]

#: The adaptive controller's three networks (Eqs. 45-47), inertia, Coriolis, gravity, with their
#: inputs (q; q and dq; q): the one list of them.
RBF_INPUTS = {"M": 2, "C": 4, "G": 2}
RBF_NETS = tuple(RBF_INPUTS)
#: The controller kinds :func:`build` makes (``controller.kind``): the one list of them.
CONTROLLER_KINDS = ("robust", "adaptive_rbf", "pd", "computed_torque")

Leaf = Float[Array, "..."]


class PlantParams(eqx.Module):
    """``[plant]`` (and ``[controller.model]``): the arm's parameters, as docs/config.md.

    ``model`` (static) is "lumped" (Table 2's ``p`` (5,), ``l`` (2,) m, ``payload_izz`` kg m^2)
    or "physical" (bars: ``m`` kg, ``l``, ``w``, ``h`` m, ``lc`` m, ``mount`` (3,) m, each (2,)
    but ``mount``); both have ``payload_mass`` kg and ``g`` m/s^2. A model's other fields are None.
    """

    model: str = eqx.field(static=True)
    payload_mass: Leaf
    g: Leaf
    p: Leaf | None = None
    l: Leaf | None = None
    payload_izz: Leaf | None = None
    m: Leaf | None = None
    w: Leaf | None = None
    h: Leaf | None = None
    lc: Leaf | None = None
    mount: Leaf | None = None


class RBFParams(eqx.Module):
    """``[controller.rbf]``: per network X in M, C, G the ``centres_X`` (inputs, nodes) rad or
    rad/s, ``width_X`` (nodes,) (or a scalar for all), ``gamma_X`` (2,) adaptation gains; ``nodes``
    the active node count (a leaf: node counts share a program) or None for all of them;
    ``leakage`` the sigma-modification gain or None (none, structurally)."""

    centres_M: Leaf
    width_M: Leaf
    gamma_M: Leaf
    centres_C: Leaf
    width_C: Leaf
    gamma_C: Leaf
    centres_G: Leaf
    width_G: Leaf
    gamma_G: Leaf
    nodes: Leaf | None = None
    leakage: Leaf | None = None


class ControllerParams(eqx.Module):
    """``[controller]``: ``kind`` (static: robust, adaptive_rbf, pd, computed_torque), the gains
    ``Kp, Ki, K, mu, Kd`` (2,) each, the ``sign`` kind (static) with its ``sign_width``, the
    model's ``model_scale``, the ``anti_windup`` kind (static) with its gain (or None); ``model``
    the controller's own plant (None: the plant without its payload, section 7.2) and ``rbf`` the
    networks (read by adaptive_rbf only; kept under the other kinds as the config resolves them,
    None when it has none)."""

    kind: str = eqx.field(static=True)
    sign: str = eqx.field(static=True)
    Kp: Leaf
    Ki: Leaf
    K: Leaf
    mu: Leaf
    Kd: Leaf
    sign_width: Leaf
    model_scale: Leaf
    anti_windup: str = eqx.field(static=True, default="none")
    anti_windup_gain: Leaf | None = None
    model: PlantParams | None = None
    rbf: RBFParams | None = None


class DisturbanceParams(eqx.Module):
    """``[disturbance]``: ``coulomb`` (2,) N m, ``viscous`` (2,) N m s/rad, ``wrench`` (6,) N and
    N m, the friction's ``sign`` kind (static) and ``sign_width`` rad/s."""

    coulomb: Leaf
    viscous: Leaf
    wrench: Leaf
    sign_width: Leaf
    sign: str = eqx.field(static=True, default="exact")


class BaseParams(eqx.Module):
    """``[base]``: ``motion`` (static) "fixed" or "hover", with the hover's amplitudes (3,) rad
    and m and frequencies (3,) Hz (kept, unused, under a fixed base)."""

    euler_amplitude: Leaf
    euler_frequency_hz: Leaf
    position_amplitude: Leaf
    position_frequency_hz: Leaf
    motion: str = eqx.field(static=True, default="fixed")


class InitialParams(eqx.Module):
    """``[initial]``: ``q`` (2,) rad and ``dq`` (2,) rad/s at t = 0."""

    q: Leaf
    dq: Leaf


class ScenarioParams(eqx.Module):
    """One scenario's parameters, a table a field (``[reference]`` is the
    :class:`~ara_jax.control.reference.SineReference` itself, ``[actuator]`` the
    :class:`~.hardware.Actuator` and ``[sensor]`` the :class:`~.hardware.Sensor`; each of the
    last two None when absent).
    The ``[sim]`` table is :class:`~.simulate.SimSettings`, static, beside the tree."""

    plant: PlantParams
    controller: ControllerParams
    disturbance: DisturbanceParams
    base: BaseParams
    reference: SineReference
    initial: InitialParams
    actuator: Actuator | None = None
    sensor: Sensor | None = None


class Accessor(NamedTuple):
    """One numeric leaf of a :class:`ScenarioParams`, or one element of its last axis.

    ``path``: the attribute names from the root; ``index``: None (the whole leaf: a value sets
    every element) or ``i`` (element ``i`` of the last axis: ``p[2]``, node ``i`` of every input
    of a centres array). Hashable, so that a program can be specialised to its accessors."""

    path: tuple[str, ...]
    index: int | None = None

    def leaf(self, tree):
        return functools.reduce(getattr, self.path, tree)

    def get(self, tree):
        x = self.leaf(tree)
        return x if self.index is None else x[..., self.index]

    def set(self, tree, value):
        """``tree`` with this leaf (or element) set to ``value`` (a scalar, or the leaf's shape),
        in the leaf's dtype."""
        old = jnp.asarray(self.leaf(tree))
        v = jnp.asarray(value, old.dtype)
        new = (
            jnp.broadcast_to(v, old.shape) if self.index is None else old.at[..., self.index].set(v)
        )
        return eqx.tree_at(self.leaf, tree, new)


def apply_axes(tree: ScenarioParams, axes: tuple[tuple[Accessor, ...], ...], row) -> ScenarioParams:
    """``tree`` with axis ``a``'s accessors set to ``row[a]`` (``row`` (n_axes,)): one scenario
    of a sweep. An axis may set several leaves (a width shared by the three networks)."""
    for a, accessors in enumerate(axes):
        for acc in accessors:
            tree = acc.set(tree, row[a])
    return tree


def cast(tree, dtype):
    """Every leaf of a concrete tree as a NumPy array of ``dtype``; the structure unchanged."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x, dtype), tree)


def build_plant(p: PlantParams, dtype) -> AbstractPlant:
    """The plant module of ``p``: a :class:`LumpedArm` or a :class:`PhysicalArm` (its bars'
    inertias from Eq. 53)."""
    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    if p.model == "physical":
        m, l, w, h = a(p.m), a(p.l), a(p.w), a(p.h)
        inertia = jnp.stack([bar_inertia(m[i], l[i], w[i], h[i]) for i in range(2)])  # Eq. 53
        return PhysicalArm(
            m=m,
            l=l,
            w=w,
            h=h,
            lc=a(p.lc),
            inertia=inertia,
            payload_mass=a(p.payload_mass),
            payload_inertia=jnp.zeros((3, 3), dtype),
            g=a(p.g),
            mount=a(p.mount),
        )
    return LumpedArm(
        p=a(p.p), l=a(p.l), payload_mass=a(p.payload_mass), payload_izz=a(p.payload_izz), g=a(p.g)
    )


def _basis(rbf: RBFParams, net: str, dtype) -> GaussianBasis:
    c = jnp.asarray(getattr(rbf, f"centres_{net}"), dtype)
    n = c.shape[-1]
    w = jnp.broadcast_to(jnp.asarray(getattr(rbf, f"width_{net}"), dtype), (n,))
    if rbf.nodes is None:
        mask = jnp.ones((n,), dtype)
    else:
        mask = (jnp.arange(n) < rbf.nodes).astype(dtype)
    return GaussianBasis(centres=c, widths=w, mask=mask)


def _neutral(sensor: Sensor) -> bool:
    """A sensor that changes nothing: no noise, no quantisation, the velocity measured; known
    only when its values are concrete (a run's own, not a sweep's traced batch). Such a sensor
    is left out, so that the run is exactly the run without one (the same program)."""
    if sensor.dq_estimate != "measured":
        return False
    vals = (sensor.q_noise_std, sensor.q_resolution, sensor.dq_noise_std)
    if any(isinstance(v, jax.core.Tracer) for v in vals):
        return False
    return all(np.all(np.asarray(v) == 0) for v in vals)


def _controller(c: ControllerParams, plant: AbstractPlant, dtype):
    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    two = lambda x: jnp.broadcast_to(a(x), (2,))  # noqa: E731
    opt = lambda x: None if x is None else a(x)  # noqa: E731 - absent: structurally
    scale = a(c.model_scale)
    if c.model is not None:
        model = build_plant(c.model, dtype).scaled(scale)
    else:
        # The payload is unknown to the controller (section 7.2): its model omits it.
        model = plant.without_payload().scaled(scale)
    sign = make_sign(c.sign, a(c.sign_width))
    anti_windup = make_anti_windup(c.anti_windup, opt(c.anti_windup_gain))
    gains = dict(Kp=a(c.Kp), Ki=a(c.Ki), K=a(c.K), mu=a(c.mu))
    if c.kind == "robust":
        return RobustController(**gains, model=model, sign=sign, anti_windup=anti_windup)
    if c.kind == "adaptive_rbf":
        r = c.rbf
        return AdaptiveRBFController(
            **gains,
            gamma_M=two(r.gamma_M),
            gamma_C=two(r.gamma_C),
            gamma_G=two(r.gamma_G),
            basis_M=_basis(r, "M", dtype),
            basis_C=_basis(r, "C", dtype),
            basis_G=_basis(r, "G", dtype),
            sign=sign,
            leakage=opt(r.leakage),
            anti_windup=anti_windup,
        )
    if c.kind == "pd":
        return PDGravityController(Kp=a(c.Kp), Kd=a(c.Kd), model=model, sign=sign)
    if c.kind == "computed_torque":
        return ComputedTorqueController(Kp=a(c.Kp), Kd=a(c.Kd), model=model, sign=sign)
    raise ValueError(f"controller kind: expected one of {CONTROLLER_KINDS}, got {c.kind!r}")


def build(params: ScenarioParams, dtype=jnp.float32) -> Scenario:
    """The :class:`~.closed_loop.Scenario` of ``params``, every array in ``dtype``; traceable
    (a sweep's program builds each lane's scenario from its traced values)."""
    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    plant = build_plant(params.plant, dtype)
    d = params.disturbance
    dist = Disturbance(
        coulomb=a(d.coulomb),
        viscous=a(d.viscous),
        wrench=a(d.wrench),
        sign=make_sign(d.sign, a(d.sign_width)),
    )
    b = params.base
    base = None
    if b.motion == "hover":
        base = HoverMotion(
            euler_amplitude=a(b.euler_amplitude),
            euler_frequency_hz=a(b.euler_frequency_hz),
            position_amplitude=a(b.position_amplitude),
            position_frequency_hz=a(b.position_frequency_hz),
        )
    # The tables that are sim modules themselves: their leaves in the run's dtype.
    ref = jax.tree_util.tree_map(a, params.reference)
    act = None if params.actuator is None else jax.tree_util.tree_map(a, params.actuator)
    sensor = params.sensor
    if sensor is not None:
        sensor = None if _neutral(sensor) else jax.tree_util.tree_map(a, sensor)
    return Scenario(
        plant=plant,
        controller=_controller(params.controller, plant, dtype),
        disturbance=dist,
        reference=ref,
        q0=a(params.initial.q),
        dq0=a(params.initial.dq),
        base=base,
        actuator=act,
        sensor=sensor,
    )
