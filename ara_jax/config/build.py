"""From a resolved flat config to a :class:`~ara_jax.sim.Scenario` (traceable).

:func:`build_scenario` only does array arithmetic on the numeric values, so it runs under ``jit``
and ``vmap``: a sweep passes a batch of numeric values and builds a batch of scenarios inside one
compiled program. The structure (controller kind, sign kinds, plant model, node counts) comes from
the non-numeric values and must be equal across a batch.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..control import (
    AdaptiveRBFController,
    ComputedTorqueController,
    PDGravityController,
    RobustController,
    make_sign,
)
from ..control.antiwindup import make_anti_windup
from ..control.basis import GaussianBasis
from ..model.plants import AbstractPlant, LumpedArm, PhysicalArm, bar_inertia
from ..sim.closed_loop import Disturbance, HoverMotion, Scenario
from ..sim.hardware import Actuator, Sensor
from ..sim.reference import SineReference
from .schema import numeric_keys

__all__ = ["build_scenario", "split_config", "build_plant"]


def split_config(cfg: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split a resolved config into (static, numeric) parts; numeric values are float64 arrays."""
    num = set(numeric_keys())
    static, numeric = {}, {}
    for k, v in cfg.items():
        if k in num and v is not None:
            numeric[k] = jnp.asarray(v) if not hasattr(v, "shape") else v
        else:
            static[k] = v
    return static, numeric


def build_plant(cfg: dict, prefix: str, dtype) -> AbstractPlant:
    """The plant described by ``prefix.*`` (``plant`` or ``controller.model``)."""
    a = lambda k: jnp.asarray(cfg[f"{prefix}.{k}"], dtype)  # noqa: E731
    if cfg[f"{prefix}.model"] == "physical":
        m, l, w, h = a("m"), a("l"), a("w"), a("h")
        inertia = jnp.stack([bar_inertia(m[i], l[i], w[i], h[i]) for i in range(2)])  # Eq. 53
        return PhysicalArm(
            m=m,
            l=l,
            w=w,
            h=h,
            lc=a("lc"),
            inertia=inertia,
            payload_mass=a("payload_mass"),
            payload_inertia=jnp.zeros((3, 3), dtype),
            g=a("g"),
            mount=a("mount"),
        )
    return LumpedArm(
        p=a("p"),
        l=a("l"),
        payload_mass=a("payload_mass"),
        payload_izz=a("payload_izz"),
        g=a("g"),
    )


def _basis(cfg, net: str, dtype) -> GaussianBasis:
    c = jnp.asarray(cfg[f"controller.rbf.centres_{net}"], dtype)
    w = jnp.asarray(cfg[f"controller.rbf.width_{net}"], dtype)
    n = c.shape[-1]
    w = jnp.broadcast_to(w, (n,))
    active = cfg.get("controller.rbf.nodes")
    if active is None:
        mask = jnp.ones((n,), dtype)
    else:
        mask = (jnp.arange(n) < active).astype(dtype)
    return GaussianBasis(centres=c, widths=w, mask=mask)


def _neutral_sensor(cfg) -> bool:
    """A [sensor] that changes nothing: no noise, no quantisation, the velocity measured; known
    only when its values are concrete (a run's own, not a sweep's traced batch). Such a sensor
    is left out, so that the run is exactly the run without one (the same program)."""
    if cfg["sensor.dq_estimate"] != "measured":
        return False
    keys = ("sensor.q_noise_std", "sensor.q_resolution", "sensor.dq_noise_std")
    vals = [cfg[k] for k in keys]
    if any(isinstance(v, jax.core.Tracer) for v in vals):
        return False
    return all(np.all(np.asarray(v) == 0) for v in vals)


def build_scenario(cfg: dict[str, Any], dtype=jnp.float32) -> Scenario:
    """Build the scenario of a resolved config; numeric values may be traced arrays."""
    a = lambda k: jnp.asarray(cfg[k], dtype)  # noqa: E731
    plant = build_plant(cfg, "plant", dtype)
    scale = a("controller.model_scale")
    if cfg.get("controller.has_model"):
        model = build_plant(cfg, "controller.model", dtype).scaled(scale)
    else:
        # The payload is unknown to the controller (section 7.2): its model omits it.
        model = plant.without_payload().scaled(scale)
    sign = make_sign(cfg["controller.sign"], a("controller.sign_width"))
    kind = cfg["controller.kind"]
    two = lambda k: jnp.broadcast_to(a(k), (2,))  # noqa: E731
    opt = lambda k: None if cfg.get(k) is None else a(k)  # noqa: E731 - absent: structurally
    anti_windup = make_anti_windup(
        cfg.get("controller.anti_windup", "none"), opt("controller.anti_windup_gain")
    )
    if kind == "robust":
        ctrl = RobustController(
            Kp=a("controller.Kp"),
            Ki=a("controller.Ki"),
            K=a("controller.K"),
            mu=a("controller.mu"),
            model=model,
            sign=sign,
            anti_windup=anti_windup,
        )
    elif kind == "adaptive_rbf":
        ctrl = AdaptiveRBFController(
            Kp=a("controller.Kp"),
            Ki=a("controller.Ki"),
            K=a("controller.K"),
            mu=a("controller.mu"),
            gamma_M=two("controller.rbf.gamma_M"),
            gamma_C=two("controller.rbf.gamma_C"),
            gamma_G=two("controller.rbf.gamma_G"),
            basis_M=_basis(cfg, "M", dtype),
            basis_C=_basis(cfg, "C", dtype),
            basis_G=_basis(cfg, "G", dtype),
            sign=sign,
            leakage=opt("controller.rbf.leakage"),
            anti_windup=anti_windup,
        )
    elif kind == "pd":
        ctrl = PDGravityController(
            Kp=a("controller.Kp"), Kd=a("controller.Kd"), model=model, sign=sign
        )
    elif kind == "computed_torque":
        ctrl = ComputedTorqueController(
            Kp=a("controller.Kp"), Kd=a("controller.Kd"), model=model, sign=sign
        )
    else:  # validated before
        raise ValueError(f"controller.kind: unknown {kind!r}")
    dist = Disturbance(
        coulomb=a("disturbance.coulomb"),
        viscous=a("disturbance.viscous"),
        wrench=a("disturbance.wrench"),
        sign=make_sign(cfg["disturbance.sign"], a("disturbance.sign_width")),
    )
    base = None
    if cfg["base.motion"] == "hover":
        base = HoverMotion(
            euler_amplitude=a("base.euler_amplitude"),
            euler_frequency_hz=a("base.euler_frequency_hz"),
            position_amplitude=a("base.position_amplitude"),
            position_frequency_hz=a("base.position_frequency_hz"),
        )
    ref = SineReference(
        offset=a("reference.offset"),
        amplitude=a("reference.amplitude"),
        frequency_hz=a("reference.frequency_hz"),
        phase=a("reference.phase"),
    )
    actuator = None
    if cfg.get("actuator.present"):
        actuator = Actuator(
            tau_max=opt("actuator.tau_max"),
            rate_max=opt("actuator.rate_max"),
            time_constant=opt("actuator.time_constant"),
        )
    sensor = None
    if cfg.get("sensor.present") and not _neutral_sensor(cfg):
        sensor = Sensor(
            q_noise_std=a("sensor.q_noise_std"),
            q_resolution=a("sensor.q_resolution"),
            dq_noise_std=a("sensor.dq_noise_std"),
            dq_filter_hz=a("sensor.dq_filter_hz"),
            seed=a("sensor.seed"),
            dq_estimate=cfg["sensor.dq_estimate"],
        )
    return Scenario(
        plant=plant,
        controller=ctrl,
        disturbance=dist,
        reference=ref,
        q0=a("initial.q"),
        dq0=a("initial.dq"),
        base=base,
        actuator=actuator,
        sensor=sensor,
    )
