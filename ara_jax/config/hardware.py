"""The ``[actuator]`` and ``[sensor]`` tables of a config: absent unless given (the paper's ideal
actuators and sensors), resolved to their keys (None where absent) and checked against the
controller's rate, the solver and the step."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from .._declare import MISSING, Derived, Spec, specs
from ..sim.hardware import MIN_LAG_STEPS, Actuator, Sensor
from ..sim.solvers import FIXED_STEP

__all__ = ["ACTUATOR_KEYS", "SENSOR_DEFAULTS", "plain_defaults", "resolve_hardware",
           "check_hardware"]  # fmt: skip


def plain_defaults(fields: dict[str, Spec]) -> dict[str, Any]:
    """The plain defaults of declared fields (none for a key without one or a derived one)."""
    return {
        k: copy.deepcopy(f.default)
        for k, f in fields.items()
        if f.default is not MISSING and not isinstance(f.default, Derived)
    }


#: The [actuator] table's keys.
ACTUATOR_KEYS = tuple(specs(Actuator))
#: A [sensor] table's defaults: a perfect sensor, until a noise is given.
SENSOR_DEFAULTS = plain_defaults(specs(Sensor))


def resolve_hardware(raw: dict, values: dict, out: dict) -> None:
    """``[actuator]`` keys as given (None where absent: that part of the actuator is absent);
    ``[sensor]`` with its defaults when the table is given, every key None otherwise."""
    for k in ACTUATOR_KEYS:
        out[f"actuator.{k}"] = values.get(f"actuator.{k}")
    out["actuator.present"] = any(out[f"actuator.{k}"] is not None for k in ACTUATOR_KEYS)
    present = isinstance(raw.get("sensor"), dict)
    out["sensor.present"] = present
    for k, default in SENSOR_DEFAULTS.items():
        v = values.get(f"sensor.{k}", default) if present else None
        if isinstance(v, list):
            v = np.asarray(v, dtype=np.float64)
        if k == "seed" and v is not None:
            v = float(v)
        out[f"sensor.{k}"] = v


def check_hardware(out: dict, problems: list[str]) -> None:
    """The resolved config's [actuator] and [sensor] against the controller's rate, the solver
    and the step (one line a problem)."""
    sampled = out["controller.control_rate_hz"] > 0
    fixed = out["sim.solver"] in FIXED_STEP
    if out["sensor.present"] and not sampled:
        problems.append(
            "controller.control_rate_hz: a [sensor] reads the arm at the controller's sample "
            "instants; expected a rate > 0"
        )
    if out["actuator.rate_max"] is not None and not sampled:
        problems.append(
            "controller.control_rate_hz: actuator.rate_max limits the command from one control "
            "sample to the next; expected a rate > 0"
        )
    if (out["actuator.present"] or out["sensor.present"]) and not fixed:
        problems.append(
            f"sim.solver: an [actuator] or [sensor] runs on the fixed-step solvers "
            f"({', '.join(FIXED_STEP)}), got {out['sim.solver']!r}"
        )
    tc = out["actuator.time_constant"]
    if tc is not None:
        floor = MIN_LAG_STEPS * float(out["sim.dt"])
        if np.any(np.asarray(tc) < floor):
            problems.append(
                f"actuator.time_constant: expected at least {MIN_LAG_STEPS} steps of sim.dt "
                f"({floor:g} s) for an accurate lag, got {np.asarray(tc).tolist()}; shorten "
                "sim.dt or drop the lag"
            )
    if out["sensor.present"] and out["sensor.seed"] != int(out["sensor.seed"]):
        problems.append(f"sensor.seed: expected a whole number, got {out['sensor.seed']}")
