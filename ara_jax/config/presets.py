"""``base.preset``: whole free-flying robots (docs/free_flight.md §9), each a set of
configuration values that a config's own keys override.

- ``"heavy"``: the paper's Table 2 arm 0.15 m under the 16 kg octocopter that hovers case 7.2's
  reference with a 2 kg payload at a 20% thrust margin (the free base's defaults, plus the
  mount, a 20 ms rotor lag and the smooth friction sign of docs/free_flight.md §10).
- ``"small"``: the paper's arm, friction, reference and arm gains scaled down by dynamic
  similarity (lengths x 0.225, masses x 0.125, times x sqrt(0.225) with gravity unchanged:
  Froude scaling, so that every torque keeps its share) to two 0.225 m, 0.125 kg links, under a
  2 kg quadrotor sized by the feasibility check: rotors 0.27 m out, 12.5 N each.

A preset fills what the config does not give: a table's keys one by one (``[rotors]
thrust_max = 15`` keeps the preset's positions), and for the arm's controller the gains of the
kind the config names (or the default kind). Numbers and their reasons: docs/free_flight.md §9.
"""

from __future__ import annotations

import copy
import re

import numpy as np

from .._declare import Derived, specs, subtables
from ..control.flight import GeometricFlightParams
from ..model.base import FreeBaseParams
from ..model.plants import TABLE2
from ..sim.params import CONTROLLER_KINDS

__all__ = ["PRESETS", "LENGTH", "MASS", "apply_preset", "froude", "preset_controller"]

#: The kinds a preset is made of: a free body under the geometric flight controller.
FREE, GEOMETRIC = FreeBaseParams.kind, GeometricFlightParams.kind

#: The small robot's scale against the paper's arm: lengths and masses (docs/free_flight.md §9).
LENGTH, MASS = 0.225, 0.125


def _ring(n: int, radius: float) -> list[list[float]]:
    """``n`` rotors evenly spaced at ``radius`` (m) in the body's x-y plane, the first at
    ``pi / n`` (the heavy octocopter's 22.5 degrees; a quad's 45)."""
    ang = np.arange(n) * 2 * np.pi / n + np.pi / n
    return np.round(np.stack([radius * np.cos(ang), radius * np.sin(ang), 0 * ang], 1), 12).tolist()


def froude(unit: str, length: float = LENGTH, mass: float = MASS) -> float:
    """The factor a quantity of ``unit`` (a declaration's unit string: ``"N m s/rad"``,
    ``"1/s^2"``, ``"kg m^2"``...) scales by when lengths scale by ``length`` and masses by
    ``mass`` with gravity unchanged: times by ``sqrt(length)``, forces by ``mass`` (N = kg m/s^2
    at fixed g), radians and plain numbers not at all. A unit it cannot read: ValueError."""
    base = {"m": length, "kg": mass, "s": length**0.5, "N": mass, "rad": 1.0, "1": 1.0}
    base["Hz"] = 1.0 / base["s"]
    factor = 1.0
    num, _, den = unit.replace("(", "").replace(")", "").partition("/")
    for part, sign in ((num, 1), (den, -1)):
        for token in part.split():
            m = re.fullmatch(r"([A-Za-z1]+)(?:\^(-?\d+))?", token)
            if not m or m.group(1) not in base:
                raise ValueError(f"froude: cannot scale the unit {unit!r} ({token!r})")
            factor *= base[m.group(1)] ** (sign * int(m.group(2) or 1))
    return factor


#: The heavy robot: the free base's defaults (body, rotors, flight gains) made one robot.
HEAVY = {
    "plant": {"model": "physical", "mount": [0.0, 0.0, -0.15]},
    "base": {"motion": FREE, "mass": 16.0, "inertia": [3.8, 3.8, 7.3]},
    "rotors": {"positions": _ring(8, 1.2), "thrust_max": 55.0, "yaw_coefficient": 0.016,
               "time_constant": 0.02},
    "flight": {"kind": GEOMETRIC, "kx": [72.0] * 3, "kv": [25.2] * 3, "kR": [1500.0] * 3,
               "kW": [200.0] * 3, "arm_compensation": "static"},
    "disturbance": {"sign": "tanh", "sign_width": 0.01},
}  # fmt: skip


def _small() -> dict:
    L, M = LENGTH, MASS
    T = L**0.5  # the time scale
    # The body: 2.0 kg, a 1.76 kg hub (a 0.2 x 0.2 x 0.08 m box) and four 0.06 kg motors
    # 0.27 m out (the heavy's 1.2 m scaled): Ixx = 1.76 (0.2^2 + 0.08^2) / 12 + 4 0.06 0.27^2 / 2.
    hub, motor, r = 1.76, 0.06, 1.2 * L
    jxy = hub * (0.2**2 + 0.08**2) / 12 + 4 * motor * r**2 / 2
    jz = hub * (0.2**2 + 0.2**2) / 12 + 4 * motor * r**2
    robot = 16.0 * M + 2 * M * 1.0  # kg: the body and the arm, no payload
    # Attitude: the heavy's 3.2 Hz (damping 1.3) on the body's roll inertia.
    w, zeta = 2 * np.pi * 3.2, 1.3
    kR = jxy * w**2
    return {
        "plant": {
            "model": "physical", "mount": [0.0, 0.0, -0.15 * L],
            **{k: [TABLE2[k] * froude(u, L, M)] * 2
               for k, u in (("m", "kg"), ("l", "m"), ("w", "m"), ("h", "m"))},
        },
        "disturbance": {"coulomb": [25.0 * froude("N m", L, M)] * 2, "sign": "tanh",
                        "sign_width": 0.01 / T},
        "reference": {"frequency_hz": [0.5 / T] * 2},
        "base": {"motion": FREE, "mass": 16.0 * M, "inertia": [jxy, jxy, jz]},
        "rotors": {"positions": _ring(4, r), "thrust_max": 12.5, "yaw_coefficient": 0.016,
                   "time_constant": 0.02},
        "flight": {"kind": GEOMETRIC, "kx": [4.0 * robot] * 3, "kv": [1.4 * robot] * 3,
                   "kR": [kR] * 3, "kW": [2 * zeta * (kR * jxy) ** 0.5] * 3,
                   "arm_compensation": "static"},
    }  # fmt: skip


#: The adaptive laws' gains (Eqs. 45-47: dW/dt = Gamma xi (ddq_r | dq_r | 1) r) carry the units
#: of the estimates over those of their drive: kg m^2 s^2 (M), kg m^2 (C), kg m^2/s^2 (G).
GAMMA_UNITS = {"M": "kg m^2 s^2", "C": "kg m^2", "G": "kg m^2/s^2"}

#: The presets by name: a nested raw config each (the arm's controller gains aside:
#: :func:`preset_controller`).
PRESETS = {"heavy": HEAVY, "small": _small()}
#: Each preset's scale against the paper's arm (length, mass) for the controller's gains.
SCALES = {"heavy": (1.0, 1.0), "small": (LENGTH, MASS)}


def preset_controller(name: str, kind: str) -> dict:
    """The arm controller's gains of kind ``kind`` (its ``gain=True`` fields, and a network's
    adaptation gains) for preset ``name``: the declared defaults scaled by their units
    (:func:`froude`; a derived default computed on the unscaled values first). Empty for a
    preset at the paper's scale."""
    length, mass = SCALES[name]
    if (length, mass) == (1.0, 1.0):
        return {}
    cls = CONTROLLER_KINDS[kind]
    own = specs(cls)
    plain = {k: f.default for k, f in own.items() if not isinstance(f.default, Derived)}
    out: dict = {}
    for k, f in own.items():
        if not f.gain:
            continue
        v = f.default.fn(plain) if isinstance(f.default, Derived) else f.default
        out[k] = (np.asarray(v, float) * froude(f.unit, length, mass)).tolist()
    if "rbf" in subtables(cls):
        from ..control.adaptive_rbf import RBFParams

        rbf = specs(RBFParams)
        out["rbf"] = {
            f"gamma_{net}": float(rbf[f"gamma_{net}"].default) * froude(u, length, mass)
            for net, u in GAMMA_UNITS.items()
        }
    return out


def _under(given: dict, preset: dict) -> dict:
    """``preset`` with ``given`` on top, table by table and key by key."""
    out = copy.deepcopy(preset)
    for k, v in given.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _under(v, out[k])
        else:
            out[k] = copy.deepcopy(v)
    return out


def apply_preset(raw: dict) -> dict:
    """The raw config with its ``base.preset``'s values under its own (unchanged without one,
    or with a name the validation will refuse)."""
    base = raw.get("base") if isinstance(raw, dict) else None
    name = base.get("preset") if isinstance(base, dict) else None
    if not isinstance(name, str) or name not in PRESETS:
        return raw
    if base.get("motion", FREE) != FREE:  # refused by the resolution, naming both keys
        return raw
    preset = copy.deepcopy(PRESETS[name])
    ctrl = raw.get("controller") if isinstance(raw.get("controller"), dict) else {}
    kind = ctrl.get("kind", CONTROLLER_KINDS.default)
    if kind in CONTROLLER_KINDS:
        gains = preset_controller(name, kind)
        if gains:
            preset["controller"] = gains
    return _under(raw, preset)
