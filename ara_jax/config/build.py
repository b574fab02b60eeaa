"""From a resolved flat config to the typed parameter tree, and to a scenario.

:func:`params_from_config` is where the configuration's ``"section.key"`` names end: it maps a
resolved config onto :class:`~ara_jax.sim.params.ScenarioParams` (a table a module, a key a
field), and :func:`accessor` maps a key (``plant.p[2]``) onto an
:class:`~ara_jax.sim.params.Accessor` of that tree. Below this layer nothing reads a key string.
Values may be traced arrays: ``build_scenario({**static, **traced})`` still builds under ``jit``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from .._declare import subtables
from .._x64 import ensure_x64
from ..control.mlp import MLPParams
from ..control.reference import SineReference
from ..sim.free_flight import PayloadStep, RotorParams, Wind
from ..sim.hardware import Actuator, Sensor
from ..sim.params import (
    BASE_KINDS,
    CONTROLLER_KINDS,
    FLIGHT_KINDS,
    Accessor,
    DisturbanceParams,
    InitialParams,
    PlantParams,
    RBFParams,
    ScenarioParams,
    build,
    build_free,
)
from ..sim.params import build_plant as _build_plant
from ..sim.scenario import Scenario

__all__ = ["build_scenario", "build_free_scenario", "build_plant", "params_from_config", "accessor"]


def _leaf(v):
    """A value as a tree leaf: arrays (NumPy or traced) as they are, numbers as float64."""
    if v is None or hasattr(v, "shape"):
        return v
    return np.asarray(v, np.float64)


def _table(cls, cfg: dict, prefix: str, **subtrees):
    """The module ``cls`` of the table ``prefix``: each field is the key ``prefix.field`` (a
    static field as it is, a numeric one as a leaf; an absent key its default, else None),
    but the ``subtrees`` given. The field names are the keys: that is what makes
    :func:`accessor`'s path the key's sections."""
    vals = {}
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}"
        if f.name in subtrees:
            vals[f.name] = subtrees[f.name]
        elif key not in cfg and f.default is not dataclasses.MISSING:
            vals[f.name] = f.default
        elif f.metadata.get("static", False):
            vals[f.name] = cfg[key]
        else:
            vals[f.name] = _leaf(cfg.get(key))
    return cls(**vals)


def params_from_config(cfg: dict[str, Any]) -> ScenarioParams:
    """The parameter tree of a resolved config (float64 leaves, or the traced values given)."""
    kind = CONTROLLER_KINDS[cfg["controller.kind"]]
    sub = {}  # the kind's own tables: the networks, the calculated model (None: not given)
    if "rbf" in subtables(kind):
        sub["rbf"] = _table(RBFParams, cfg, "controller.rbf")
    if "mlp" in subtables(kind):
        has = cfg.get("controller.has_mlp")
        sub["mlp"] = _table(MLPParams, cfg, "controller.mlp") if has else None
    if "model" in subtables(kind):
        has = cfg.get("controller.has_model")
        sub["model"] = _table(PlantParams, cfg, "controller.model") if has else None
    tables = {
        "plant": _table(PlantParams, cfg, "plant"),
        "controller": _table(kind, cfg, "controller", **sub),
        "disturbance": _table(DisturbanceParams, cfg, "disturbance"),
        "base": _table(BASE_KINDS[cfg["base.motion"]], cfg, "base"),
        "reference": _table(SineReference, cfg, "reference"),
        "initial": _table(InitialParams, cfg, "initial"),
        "actuator": _table(Actuator, cfg, "actuator") if cfg.get("actuator.present") else None,
        "sensor": _table(Sensor, cfg, "sensor") if cfg.get("sensor.present") else None,
    }
    for name in BASE_KINDS[cfg["base.motion"]].tables:  # the base kind's own tables
        tables[name] = _table(_BASE_TABLES[name](cfg), cfg, name)
    return ScenarioParams(**tables)


#: The module of each table a base kind may need (``AbstractBaseParams.tables``), for a config.
_BASE_TABLES = {
    "rotors": lambda cfg: RotorParams,
    "wind": lambda cfg: Wind,
    "payload_step": lambda cfg: PayloadStep,
    "flight": lambda cfg: FLIGHT_KINDS[cfg["flight.kind"]],
}


def accessor(key: str, index: int | None = None) -> Accessor:
    """The accessor of a resolved numeric key (``controller.rbf.centres_M``) on the tree, the
    whole leaf or element ``index`` of its last axis: the key's sections are the path."""
    return Accessor(tuple(key.split(".")), index)


def build_plant(cfg: dict, prefix: str, dtype):
    """The plant described by ``prefix.*`` (``plant`` or ``controller.model``)."""
    return _build_plant(_table(PlantParams, cfg, prefix), dtype)


def build_scenario(cfg: dict[str, Any], dtype=jnp.float32) -> Scenario:
    """Build the scenario of a resolved config; numeric values may be traced arrays. At
    ``dtype`` float64 JAX's 64-bit mode is turned on first, if it is off (``ara_jax._x64``)."""
    _x64_for(dtype)
    return build(params_from_config(cfg), dtype)


def build_free_scenario(cfg: dict[str, Any], dtype=jnp.float64):
    """The :class:`~ara_jax.sim.free_flight.FreeFlightScenario` of a resolved free-base config,
    every array in ``dtype`` (float64 turns JAX's 64-bit mode on first, if it is off)."""
    _x64_for(dtype)
    return build_free(params_from_config(cfg), dtype)


def _x64_for(dtype) -> None:
    """Where a float64 computation starts: JAX's 64-bit mode on, else its arrays are float32."""
    if jnp.dtype(dtype) == jnp.dtype("float64"):
        ensure_x64()
