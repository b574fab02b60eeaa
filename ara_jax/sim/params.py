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

from .._declare import NONNEG, POS, choice, param
from ..control.adaptive_rbf import RBF_INPUTS, RBF_NETS, RBFParams
from ..control.flight import FLIGHT_KINDS, AbstractFlightParams
from ..control.kinds import CONTROLLER_KINDS, AbstractControllerParams
from ..control.reference import SineReference
from ..control.sign import SIGN_KINDS, make_sign
from ..model.base import BASE_KINDS, AbstractBaseParams
from ..model.disturbance import Disturbance
from ..model.floating import FreeState
from ..model.params import PlantParams, build_plant
from ..model.rotation import quat_from_euler
from .free_flight import FreeFlightScenario, PayloadStep, RotorParams, Wind, free_flyer
from .hardware import Actuator, Sensor
from .scenario import Scenario

__all__ = [
    "PlantParams",
    "RBFParams",
    "AbstractControllerParams",
    "DisturbanceParams",
    "AbstractBaseParams",
    "InitialParams",
    "ScenarioParams",
    "Accessor",
    "apply_axes",
    "build",
    "build_free",
    "build_plant",
    "cast",
    # the control layer's registries, named here for the layers above
    "CONTROLLER_KINDS",
    "BASE_KINDS",
    "FLIGHT_KINDS",
    "RBF_INPUTS",
    "RBF_NETS",
]

Leaf = Float[Array, "..."]


class DisturbanceParams(eqx.Module):
    """``[disturbance]``: ``coulomb`` (2,) N m, ``viscous`` (2,) N m s/rad, ``wrench`` (6,) N and
    N m, the friction's ``sign`` kind (static) and ``sign_width`` rad/s."""

    coulomb: Leaf = param(unit="N m", default=[25.0, 25.0], doc="Coulomb friction", **NONNEG)
    viscous: Leaf = param(unit="N m s/rad", default=[0.0, 0.0], doc="viscous friction", **NONNEG)
    wrench: Leaf = param(
        "vec", 6, unit="N, N m", default=[0.0] * 6,
        doc="force and moment the end effector exerts, earth frame",
    )  # fmt: skip
    sign_width: Leaf = param(
        "float", unit="rad/s", default=0.01, doc="a smooth friction sign's width", **POS
    )
    sign: str = choice(SIGN_KINDS, "exact", doc="the friction's sign function")


class InitialParams(eqx.Module):
    """``[initial]``: ``q`` (2,) rad and ``dq`` (2,) rad/s at t = 0."""

    q: Leaf = param(unit="rad", default=[0.1, 0.11], doc="joint angles at t = 0")
    dq: Leaf = param(unit="rad/s", default=[0.0, 0.0], doc="joint velocities at t = 0")
    # A free base's (base.motion = "free"), None otherwise.
    base_position: Leaf | None = param(
        "vec", 3, optional=True, unit="m", default_text="flight.position (a free base)",
        doc="the body origin, earth frame",
    )  # fmt: skip
    base_euler: Leaf | None = param(
        "vec", 3, optional=True, unit="rad", default_text="[0, 0, flight.yaw] (a free base)",
        doc="the body's ZYX Euler angles [phi, theta, psi] (Eq. 1)",
    )  # fmt: skip
    base_velocity: Leaf | None = param(
        "vec", 3, optional=True, unit="m/s", default_text="[0, 0, 0] (a free base)",
        doc="the body origin's velocity, earth frame",
    )  # fmt: skip
    base_rates: Leaf | None = param(
        "vec", 3, optional=True, unit="rad/s", default_text="[0, 0, 0] (a free base)",
        doc="the body's angular velocity, body axes",
    )  # fmt: skip


class ScenarioParams(eqx.Module):
    """One scenario's parameters, a table a field (``[reference]`` is the
    :class:`~ara_jax.control.reference.SineReference` itself, ``[actuator]`` the
    :class:`~.hardware.Actuator` and ``[sensor]`` the :class:`~.hardware.Sensor`; each of the
    last two None when absent).
    The ``[sim]`` table is :class:`~.simulate.SimSettings`, static, beside the tree."""

    plant: PlantParams
    controller: AbstractControllerParams
    disturbance: DisturbanceParams
    base: AbstractBaseParams
    reference: SineReference
    initial: InitialParams
    actuator: Actuator | None = None
    sensor: Sensor | None = None
    # A free base's tables (base.motion = "free"), None otherwise.
    rotors: RotorParams | None = None
    wind: Wind | None = None
    flight: AbstractFlightParams | None = None
    payload_step: PayloadStep | None = None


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
    base = params.base.build(dtype)
    # The tables that are sim modules themselves: their leaves in the run's dtype.
    ref = jax.tree_util.tree_map(a, params.reference)
    act = None if params.actuator is None else jax.tree_util.tree_map(a, params.actuator)
    sensor = params.sensor
    if sensor is not None:
        sensor = None if _neutral(sensor) else jax.tree_util.tree_map(a, sensor)
    return Scenario(
        plant=plant,
        controller=params.controller.build(plant, dtype),
        disturbance=dist,
        reference=ref,
        q0=a(params.initial.q),
        dq0=a(params.initial.dq),
        base=base,
        actuator=act,
        sensor=sensor,
    )


def build_free(params: ScenarioParams, dtype=jnp.float64) -> FreeFlightScenario:
    """The :class:`~.free_flight.FreeFlightScenario` of a free base's ``params``
    (``base.motion = "free"``: a physical plant, ``rotors``, ``wind`` and ``flight`` given), every
    array in ``dtype``; traceable. The arm's controller is the one :func:`build` makes (its
    model from the plant as there); the flight controller sees the true robot."""
    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    arm = build(params, dtype)
    robot = free_flyer(arm.plant, params.base.build(dtype))
    rotors, thrust_max, lag = params.rotors.build(dtype)
    step = params.payload_step
    step = jax.tree_util.tree_map(a, step) if step is not None and step.given else None
    ini = params.initial
    x0 = FreeState(
        p=a(ini.base_position),
        quat=quat_from_euler(a(ini.base_euler)),
        v=a(ini.base_velocity),
        w=a(ini.base_rates),
        q=arm.q0,
        dq=arm.dq0,
    )
    return FreeFlightScenario(
        robot=robot,
        rotors=rotors,
        thrust_max=thrust_max,
        wind=jax.tree_util.tree_map(a, params.wind),
        flight=params.flight.build(robot, rotors, dtype),
        arm=arm.controller,
        reference=arm.reference,
        disturbance=arm.disturbance,
        x0=x0,
        time_constant=lag,
        plant=arm.plant,
        actuator=arm.actuator,
        tip_wrench=not _zero(params.disturbance.wrench),
        sensor=arm.sensor,
        payload_step=step,
    )


def _zero(x) -> bool:
    """Whether ``x`` is known to be zero (concrete, every element 0); a traced value is not."""
    return not isinstance(x, jax.core.Tracer) and bool(np.all(np.asarray(x) == 0))
