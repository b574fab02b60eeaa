"""A free base's part of the configuration (``base.motion = "free"``, docs/free_flight.md §11):
the ``[rotors]``, ``[wind]`` and ``[flight]`` tables and ``initial.base_*``, resolved only for a
free base, and the checks that need the whole robot (the rotors' layout and their authority).

Which base kind reads which of these follows from the kinds' declarations
(``AbstractBaseParams.tables`` and ``initial``, :func:`readers`). Under another base these keys are
unread (a notice, :mod:`.load`), but a ``[flight]`` table is an error: a flight controller needs a
base kind that reads it.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._declare import resolve_declared, specs
from ..control.flight import FLIGHT_KINDS, allocation_rank
from ..model.base import BASE_KINDS
from ..sim.hardware import MIN_LAG_STEPS
from ..sim.loops import LOOPS, AbstractLoop
from ..sim.simulate import rate_problem
from ..sim.solvers import MANIFOLD

__all__ = [
    "FREE_TABLES",
    "FREE_INITIAL",
    "readers",
    "reads",
    "config_loop",
    "key_readers",
    "resolve_free",
    "hover_thrust",
]


def readers(table: str) -> tuple[str, ...]:
    """The base kinds (``base.motion`` names) whose declaration reads ``[table]``
    (``AbstractBaseParams.tables``; ``("free",)`` for ``"flight"``)."""
    return tuple(k for k, cls in BASE_KINDS.items() if table in cls.tables)


def reads(cfg: dict, table: str) -> bool:
    """Whether a resolved config's base kind reads ``[table]``."""
    return table in BASE_KINDS[cfg["base.motion"]].tables


def _said(kinds) -> str:
    """Base kinds as a message says them: ``'free'`` or ``'free' or 'other'``."""
    return " or ".join(repr(k) for k in kinds)


def config_loop(cfg: dict) -> AbstractLoop:
    """The loop that runs a resolved config's base kind (:data:`~ara_jax.sim.loops.LOOPS`)."""
    return LOOPS[BASE_KINDS[cfg["base.motion"]].loop]


#: The tables some base kind needs beyond every base's (``AbstractBaseParams.tables``: a free
#: base's ``rotors``, ``wind``, ``flight``), resolved only for a kind that needs them.
FREE_TABLES = tuple(dict.fromkeys(t for cls in BASE_KINDS.values() for t in cls.tables))
#: The initial-state keys some base kind reads beyond the arm's (``AbstractBaseParams.initial``).
FREE_INITIAL = tuple(dict.fromkeys(k for cls in BASE_KINDS.values() for k in cls.initial))
#: The solver a free base runs unless ``sim.solver`` says otherwise: the Runge-Kutta-Munthe-Kaas
#: RK4 on the attitude's manifold (``sim/solvers.py::MANIFOLD`` has Euler and Heun too).
FREE_SOLVER = "rk4"


def key_readers(key: str) -> tuple[str, ...] | None:
    """The base kinds that read ``key`` (dotted, a table or a key), or None where every base
    kind reads it (a key outside the kinds' own tables and initial state)."""
    table, _, name = key.partition(".")
    if table in FREE_TABLES:
        return readers(table)
    name = name.split("[")[0]
    if table == "initial" and name in FREE_INITIAL:
        return tuple(k for k, cls in BASE_KINDS.items() if name in cls.initial)
    return None


def _table(values: dict, out: dict, table: str, cls) -> None:
    fields = resolve_declared(specs(cls), table, values)
    out.update({f"{table}.{k}": v for k, v in fields.items()})


def _per_rotor(out: dict, k: int, problems: list[str]) -> None:
    """Every per-rotor key one number or k of them."""
    from ..sim.free_flight import RotorParams

    tables = (("rotors", RotorParams), ("flight", FLIGHT_KINDS[out["flight.kind"]]))
    for table, cls in tables:
        for name, f in specs(cls).items():
            key = f"{table}.{name}"
            v = out.get(key)
            if f.kind == "per_rotor" and v is not None:
                _one_per_rotor(key, v, k, problems)


def _one_per_rotor(key: str, v, k: int, problems: list[str]) -> None:
    n = np.size(v)
    if np.ndim(v) > 1 or (np.ndim(v) == 1 and n != k):
        problems.append(
            f"{key}: expected one number or {k} (one per rotor of rotors.positions), got {n}"
        )


def resolve_free(
    raw: dict, values: dict, out: dict, problems: list[str], resolve_kind: Callable
) -> None:
    """Add a free base's tables to the resolved ``out`` (``base.motion = "free"``) and check
    them; for another base, refuse a ``[flight]`` table. ``resolve_kind(table, values, out,
    problems)`` resolves a kind table (the schema's)."""
    from ..sim.free_flight import PayloadStep, RotorParams, Wind

    motion = out["base.motion"]
    flight = _said(readers("flight"))
    if not reads(out, "flight") and out.get("base.preset") is not None:
        problems.append(
            f"base.preset: {out['base.preset']!r} is a free-flying robot; it needs base.motion "
            f"= {flight} (or no base.motion), got {motion!r}"
        )
    if not reads(out, "flight"):
        if isinstance(raw.get("flight"), dict) or any(k.startswith("flight.") for k in values):
            problems.append(
                f"flight: a flight controller needs base.motion = {flight}, got {motion!r} "
                f"(the body's motion is prescribed or fixed); set base.motion = {flight} or "
                "drop [flight]"
            )
        return
    _table(values, out, "rotors", RotorParams)
    _table(values, out, "wind", Wind)
    _table(values, out, "payload_step", PayloadStep)
    resolve_kind("flight", values, out, problems)
    # The body starts at the flight controller's set point, if its kind has one.
    position = out.get("flight.position", np.zeros(3))
    yaw = float(out.get("flight.yaw", 0.0))
    given = {
        "base_position": np.asarray(position, np.float64),
        "base_euler": np.asarray([0.0, 0.0, yaw]),
        "base_velocity": np.zeros(3),
        "base_rates": np.zeros(3),
    }
    for name, default in given.items():
        out[f"initial.{name}"] = values.get(f"initial.{name}", default)
    # The free loop's own settings: a manifold Runge-Kutta step (RK4 unless asked), float64
    # unless asked (compensated: float32 with two-sum accumulation, as on a prescribed base).
    solver = values.get("sim.solver", FREE_SOLVER)
    if solver not in MANIFOLD:
        problems.append(
            f"sim.solver: a free base runs a manifold Runge-Kutta step (the attitude on its "
            f"group); expected one of {', '.join(repr(k) for k in MANIFOLD)}, got {solver!r}"
        )
        solver = FREE_SOLVER
    out["sim.solver"] = solver
    precision = values.get("sim.precision", "float64")
    if values.get("sim.x64"):
        precision = "float64"
    out["sim.precision"] = precision
    out["sim.x64"] = precision == "float64"
    _check_rate(out, problems)
    _check_rotors(out, problems)
    _check_payload_step(out, problems)


def _check_payload_step(out: dict, problems: list[str]) -> None:
    """A payload step gives both its keys, happens within the run, and leaves a robot the rotors
    can still hold level (the static hover figure with the new payload)."""
    time, mass = out.get("payload_step.time"), out.get("payload_step.mass")
    if (time is None) != (mass is None):
        given, missing = ("time", "mass") if mass is None else ("mass", "time")
        problems.append(
            f"payload_step.{missing}: a payload step needs both time and mass; "
            f"payload_step.{given} is given alone"
        )
        return
    if time is None:
        return
    if not time < float(out["sim.t_final"]):
        problems.append(
            f"payload_step.time: expected a time within the run (< sim.t_final = "
            f"{float(out['sim.t_final']):g} s), got {float(time):g}"
        )
    if problems:
        return
    need, t_max = _unheld({**out, "plant.payload_mass": float(mass)})
    if need is not None:
        problems.append(
            f"payload_step.mass: hovering with a {float(mass):g} kg payload needs "
            f"{need.min():.1f} to {need.max():.1f} N per rotor, outside [0, {t_max.max():g}] N: "
            "the rotors cannot hold the robot after the step"
        )


def _check_rate(out: dict, problems: list[str]) -> None:
    problem = rate_problem(float(out["flight.rate_hz"]), float(out["sim.dt"]), "flight.rate_hz")
    if problem:
        problems.append(problem)


def _check_rotors(out: dict, problems: list[str]) -> None:
    """The rotors' checks, in order, each needing the ones before it to pass (the layout's
    size, the per-rotor keys, the spins, the rank, the lag, the hover thrust)."""
    mine: list[str] = []
    _rotor_problems(out, mine, clean=not problems)
    problems += mine


def _rotor_problems(out: dict, problems: list[str], clean: bool) -> None:
    """``clean``: the rest of the config has no problem (the hover figure builds the robot)."""
    pos = np.asarray(out["rotors.positions"], np.float64)
    k = pos.shape[0]
    if out["rotors.spin"] is None:  # alternating, as neighbours of a symmetric layout turn
        out["rotors.spin"] = np.asarray([(-1.0) ** i for i in range(k)])
    if k < 4:
        problems.append(
            f"rotors.positions: expected at least 4 rotors (the thrust and three moments), got {k}"
        )
        return
    _per_rotor(out, k, problems)
    if problems:
        return
    spin = np.broadcast_to(np.asarray(out["rotors.spin"], np.float64), (k,))
    if not np.all(np.abs(spin) == 1.0):
        problems.append(f"rotors.spin: expected +1 or -1 per rotor, got {spin.tolist()}")
        return
    rank = allocation_rank(pos, spin, out["rotors.yaw_coefficient"])
    if rank < 4:
        problems.append(
            f"rotors.positions: the layout produces only {rank} of the thrust and the three "
            "moments (rank < 4): rotors on one line, or no yaw torque (rotors.spin all one "
            "sign, or rotors.yaw_coefficient = 0)"
        )
        return
    tc = out["rotors.time_constant"]
    floor = MIN_LAG_STEPS * float(out["sim.dt"])
    if tc is not None and float(tc) < floor:
        problems.append(
            f"rotors.time_constant: expected at least {MIN_LAG_STEPS} steps of sim.dt "
            f"({floor:g} s) for an "
            f"accurate lag, got {float(tc):g}; shorten sim.dt or drop the lag"
        )
    if problems or not clean:
        return
    need, t_max = _unheld(out)
    if need is not None:
        worst = int(np.argmax(need - t_max))
        problems.append(
            f"rotors.thrust_max: hovering level with the arm at initial.q needs "
            f"{need.min():.1f} to {need.max():.1f} N per rotor (rotor {worst + 1}: "
            f"{need[worst]:.1f} N), outside [0, {t_max[worst]:g}] N: the rotors cannot hold "
            "the robot"
        )


def _unheld(cfg: dict):
    """``(need, thrust_max)`` (k,) N each where the rotors cannot hold the config's robot level
    (:func:`hover_thrust` outside ``[0, rotors.thrust_max]`` for some rotor), else ``(None,
    thrust_max)``."""
    need = hover_thrust(cfg)
    t_max = np.broadcast_to(np.asarray(cfg["rotors.thrust_max"], np.float64), need.shape)
    return (need if np.any(need > t_max) or np.any(need < 0.0) else None), t_max


@jax.jit
def _hover(robot, rotors, q):
    from ..control.flight import Allocation
    from ..sim.free_flight import hover_thrust as thrust_at

    z = jnp.zeros_like(q)
    return thrust_at(robot, Allocation.of(rotors), q, z, z)[1]


def hover_thrust(cfg: dict) -> np.ndarray:
    """Each rotor's thrust (k,), N, that holds a free base's robot still and level with the arm
    at rest at ``initial.q`` (its weight and the arm's moment about the body origin, allocated
    by least squares): the static hover figure."""
    from ..sim.free_flight import free_flyer
    from ..sim.params import build_plant
    from .build import params_from_config

    # A check of the config, not a run: in float64 inside JAX's scoped 64-bit mode, so that
    # loading a config changes no process-wide setting (a float64 run turns it on where it starts).
    with jax.enable_x64(True):
        dtype = jnp.float64
        params = params_from_config(cfg)
        robot = free_flyer(build_plant(params.plant, dtype), params.base.build(dtype))
        rotors = params.rotors.build(dtype)[0]
        return np.asarray(_hover(robot, rotors, jnp.asarray(cfg["initial.q"], dtype)), np.float64)
