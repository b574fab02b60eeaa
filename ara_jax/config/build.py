"""From a resolved flat config to the typed parameter tree, and to a scenario.

:func:`params_from_config` is where the configuration's ``"section.key"`` names end: it maps a
resolved config onto :class:`~ara_jax.sim.params.ScenarioParams` (a table a module, a key a
field), and :func:`accessor` maps a key (``plant.p[2]``) onto an
:class:`~ara_jax.sim.params.Accessor` of that tree. Below this layer nothing reads a key string.
Values may be traced arrays: ``build_scenario({**static, **traced})`` still builds under ``jit``.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from ..control.reference import SineReference
from ..sim.hardware import Actuator, Sensor
from ..sim.params import (
    RBF_NETS,
    Accessor,
    BaseParams,
    ControllerParams,
    DisturbanceParams,
    InitialParams,
    PlantParams,
    RBFParams,
    ScenarioParams,
    build,
)
from ..sim.params import build_plant as _build_plant
from ..sim.scenario import Scenario

__all__ = ["build_scenario", "build_plant", "params_from_config", "accessor"]

#: The keys of a plant table (``plant.*`` and ``controller.model.*``), as PlantParams' fields.
_PLANT_KEYS = ("payload_mass", "g", "p", "l", "payload_izz", "m", "w", "h", "lc", "mount")


def _leaf(v):
    """A value as a tree leaf: arrays (NumPy or traced) as they are, numbers as float64."""
    if v is None or hasattr(v, "shape"):
        return v
    return np.asarray(v, np.float64)


def _plant(cfg: dict, prefix: str) -> PlantParams:
    vals = {k: _leaf(cfg.get(f"{prefix}.{k}")) for k in _PLANT_KEYS}
    return PlantParams(model=cfg[f"{prefix}.model"], **vals)


def params_from_config(cfg: dict[str, Any]) -> ScenarioParams:
    """The parameter tree of a resolved config (float64 leaves, or the traced values given)."""
    v = lambda k: _leaf(cfg.get(k))  # noqa: E731
    rbf = None
    if "controller.rbf.centres_M" in cfg:  # resolved (and kept, unused) under other kinds too
        fields = {f"{f}_{n}": v(f"controller.rbf.{f}_{n}") for n in RBF_NETS
                  for f in ("centres", "width", "gamma")}  # fmt: skip
        rbf = RBFParams(
            **fields, nodes=v("controller.rbf.nodes"), leakage=v("controller.rbf.leakage")
        )
    controller = ControllerParams(
        kind=cfg["controller.kind"],
        sign=cfg["controller.sign"],
        Kp=v("controller.Kp"),
        Ki=v("controller.Ki"),
        K=v("controller.K"),
        mu=v("controller.mu"),
        Kd=v("controller.Kd"),
        sign_width=v("controller.sign_width"),
        model_scale=v("controller.model_scale"),
        anti_windup=cfg.get("controller.anti_windup", "none"),
        anti_windup_gain=v("controller.anti_windup_gain"),
        model=_plant(cfg, "controller.model") if cfg.get("controller.has_model") else None,
        rbf=rbf,
    )
    actuator = None
    if cfg.get("actuator.present"):
        actuator = Actuator(
            tau_max=v("actuator.tau_max"),
            rate_max=v("actuator.rate_max"),
            time_constant=v("actuator.time_constant"),
        )
    sensor = None
    if cfg.get("sensor.present"):
        sensor = Sensor(
            q_noise_std=v("sensor.q_noise_std"),
            q_resolution=v("sensor.q_resolution"),
            dq_noise_std=v("sensor.dq_noise_std"),
            dq_filter_hz=v("sensor.dq_filter_hz"),
            seed=v("sensor.seed"),
            dq_estimate=cfg["sensor.dq_estimate"],
        )
    return ScenarioParams(
        plant=_plant(cfg, "plant"),
        controller=controller,
        disturbance=DisturbanceParams(
            coulomb=v("disturbance.coulomb"),
            viscous=v("disturbance.viscous"),
            wrench=v("disturbance.wrench"),
            sign_width=v("disturbance.sign_width"),
            sign=cfg["disturbance.sign"],
        ),
        base=BaseParams(
            euler_amplitude=v("base.euler_amplitude"),
            euler_frequency_hz=v("base.euler_frequency_hz"),
            position_amplitude=v("base.position_amplitude"),
            position_frequency_hz=v("base.position_frequency_hz"),
            motion=cfg["base.motion"],
        ),
        reference=SineReference(
            offset=v("reference.offset"),
            amplitude=v("reference.amplitude"),
            frequency_hz=v("reference.frequency_hz"),
            phase=v("reference.phase"),
        ),
        initial=InitialParams(q=v("initial.q"), dq=v("initial.dq")),
        actuator=actuator,
        sensor=sensor,
    )


def accessor(key: str, index: int | None = None) -> Accessor:
    """The accessor of a resolved numeric key (``controller.rbf.centres_M``) on the tree, the
    whole leaf or element ``index`` of its last axis: the key's sections are the path."""
    return Accessor(tuple(key.split(".")), index)


def build_plant(cfg: dict, prefix: str, dtype):
    """The plant described by ``prefix.*`` (``plant`` or ``controller.model``)."""
    return _build_plant(_plant(cfg, prefix), dtype)


def build_scenario(cfg: dict[str, Any], dtype=jnp.float32) -> Scenario:
    """Build the scenario of a resolved config; numeric values may be traced arrays."""
    return build(params_from_config(cfg), dtype)
