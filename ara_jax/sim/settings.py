"""The static settings of a run (``[sim]``): the horizon, the step, the solver, the saved
samples, the sampled controllers' rates, the divergence bounds and the precision.
:class:`SimSettings` is hashable: changing it recompiles, changing any scenario value does not."""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from .._declare import NONNEG, POS, Spec, setting
from .._x64 import ensure_x64
from .solvers import ADAPTIVE, FIXED_STEP

__all__ = [
    "SimSettings",
    "sample_steps",
    "rate_problem",
    "PRECISIONS",
    "precision_dtype",
    "SIM_CONFIG_KEYS",
]

#: ``sim.precision``: the arithmetic of a run. ``"float32"`` plain single precision (fast; its
#: state drifts by one rounding per step: an approximation, docs/precision.md); ``"compensated"``
#: float32 arithmetic with the state and the metric integrals accumulated by compensated (two-sum)
#: summation (the default: agrees with float64 to ~1e-4 relative); ``"float64"`` double precision.
PRECISIONS = ("float32", "compensated", "float64")


#: ``[sim]`` keys that are no field of :class:`SimSettings`: the old spelling of the precision.
SIM_CONFIG_KEYS = {
    "x64": Spec(
        "bool", numeric=False, default_text="false (sim.precision decides)",
        doc="alias: true is precision = 'float64'",
    ),
}  # fmt: skip


def precision_dtype(precision: str):
    """The dtype every array of a run at ``precision`` is built in: float64 for "float64" (JAX's
    64-bit mode is turned on here if it is off: where a float64 run starts), else float32 (the
    compensated solvers accumulate in float32 pairs)."""
    if precision == "float64":
        ensure_x64()
        return jnp.float64
    return jnp.float32


@dataclasses.dataclass(frozen=True)
class SimSettings:
    """Static settings of a run (changing them recompiles).

    ``t_final`` s, ``dt`` s (the step of fixed-step solvers, the first step of adaptive ones),
    ``solver``: the solver strategy, a lean fixed-step class (:class:`~.solvers.LeanHeun`...,
    constructed with ``dt``) or a diffrax adaptive solver class (``diffrax.Tsit5``...), or its
    name in :data:`~.solvers.FIXED_STEP` / :data:`~.solvers.ADAPTIVE` (euler, heun, rk4;
    tsit5, dopri5, dopri8), ``save_dt`` s (a multiple of dt
    dividing t_final), ``settle_time`` s, ``control_rate_hz`` (0 continuous; else 1/(rate dt) a
    whole number of steps), divergence bounds ``q_bound`` rad and ``dq_bound`` rad/s (a free base's
    ``tilt_bound`` rad and ``position_bound`` m), the
    adaptive solver's ``rtol``/``atol``, and ``precision`` (one of :data:`PRECISIONS`; the
    scenario must be built in :attr:`dtype`).
    """

    t_final: float = setting("float", 10.0, unit="s", doc="the horizon", **POS)
    dt: float = setting("float", 2e-4, unit="s", doc="the (first) step", **POS)
    solver: str | type = setting("str", "heun", choices=(*FIXED_STEP, *ADAPTIVE))
    save_dt: float = setting("float", 0.01, unit="s", doc="the saved samples' spacing", **POS)
    settle_time: float = setting(
        "float", 2.0, unit="s", doc="the *_settled metrics start here", **NONNEG
    )
    control_rate_hz: float = 0.0  # the [controller] table's key
    flight_rate_hz: float = 0.0  # a free base's flight controller ([flight] rate_hz)
    q_bound: float = setting("float", 50.0, unit="rad", doc="|q| past it: diverged", **POS)
    dq_bound: float = setting("float", 1000.0, unit="rad/s", doc="|dq| past it: diverged", **POS)
    tilt_bound: float = setting(
        "float", 1.0, unit="rad", doc="a free base tilted past it: diverged", **POS
    )
    position_bound: float = setting(
        "float", 10.0, unit="m", doc="a free base this far from its set point: diverged", **POS
    )
    rtol: float = setting("float", 1e-6, doc="adaptive solvers' relative tolerance", **POS)
    atol: float = setting("float", 1e-8, doc="adaptive solvers' absolute tolerance", **POS)
    max_steps: int = 1_000_000
    precision: str = setting(
        "str", "compensated", choices=PRECISIONS,
        doc="float32 (plain, an approximation), compensated (float32 arithmetic with "
        "compensated accumulation: the default) or float64",
    )  # fmt: skip

    def __post_init__(self):
        if self.precision not in PRECISIONS:
            raise ValueError(
                f"sim.precision: expected one of {', '.join(map(repr, PRECISIONS))}, "
                f"got {self.precision!r}"
            )
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"sim.dt: expected a finite value > 0, got {self.dt}")
        if not (self.t_final > 0 and math.isfinite(self.t_final)):
            raise ValueError(f"sim.t_final: expected a finite value > 0, got {self.t_final}")
        if self.dt > self.t_final:
            raise ValueError(f"sim.dt: expected dt <= t_final ({self.t_final}), got {self.dt}")
        if self.solver_type is None:
            raise ValueError(
                f"sim.solver: expected one of {sorted(FIXED_STEP) + sorted(ADAPTIVE)}, "
                f"got {self.solver!r}"
            )
        _whole(self.t_final / self.dt, "sim.dt", "a step that divides t_final")
        _whole(self.save_dt / self.dt, "sim.save_dt", "a whole multiple of dt")
        if self.n_steps % self.save_every:
            raise ValueError("sim.save_dt: expected a save interval that divides t_final")
        if not (0 <= self.settle_time < self.t_final):
            raise ValueError(
                f"sim.settle_time: expected 0 <= settle_time < t_final, got {self.settle_time}"
            )
        if self.control_rate_hz < 0:
            raise ValueError(
                f"controller.control_rate_hz: expected >= 0, got {self.control_rate_hz}"
            )
        for rate, key in (
            (self.control_rate_hz, "controller.control_rate_hz"),
            (self.flight_rate_hz, "flight.rate_hz"),
        ):
            problem = rate_problem(rate, self.dt, key)
            if problem:
                raise ValueError(problem)

    @property
    def n_steps(self) -> int:
        return int(round(self.t_final / self.dt))

    @property
    def save_every(self) -> int:
        return max(1, int(round(self.save_dt / self.dt)))

    @property
    def n_save(self) -> int:
        return self.n_steps // self.save_every

    @property
    def settle_step(self) -> int:
        return int(round(self.settle_time / self.dt))

    @property
    def hold_steps(self) -> int:
        return sample_steps(self.control_rate_hz, self.dt)

    @property
    def flight_hold_steps(self) -> int | None:
        """A free base's flight controller's steps per sample (None: continuous)."""
        return sample_steps(self.flight_rate_hz, self.dt) or None

    @property
    def solver_type(self) -> type | None:
        """The solver's class (None for an unknown name or class)."""
        if isinstance(self.solver, str):
            return FIXED_STEP.get(self.solver) or ADAPTIVE.get(self.solver)
        known = (*FIXED_STEP.values(), *ADAPTIVE.values())
        return self.solver if isinstance(self.solver, type) and self.solver in known else None

    @property
    def fixed_step(self) -> bool:
        return self.solver_type in FIXED_STEP.values()

    @property
    def dtype(self):
        """The dtype every array of the run is built in (:func:`precision_dtype`)."""
        return precision_dtype(self.precision)

    @property
    def compensated(self) -> bool:
        return self.precision == "compensated"

    def check_dtype(self, dtype) -> None:
        """Raise unless a scenario of ``dtype`` is what this precision runs (no silent casts)."""
        if jnp.dtype(dtype) != jnp.dtype(self.dtype):
            raise ValueError(
                f"sim.precision: {self.precision!r} runs {jnp.dtype(self.dtype).name} scenarios, "
                f"got one built in {jnp.dtype(dtype).name}"
                + (
                    " (a float64 scenario needs JAX's 64-bit mode on when it is built: "
                    "jax.config.update('jax_enable_x64', True))"
                    if self.precision == "float64"
                    else ""
                )
            )


def sample_steps(rate_hz: float, dt: float) -> int:
    """Steps of ``dt`` (s) per sample of a controller sampled at ``rate_hz`` (0: continuous)."""
    return 0 if rate_hz <= 0 else int(round(1.0 / (rate_hz * dt)))


def rate_problem(rate_hz: float, dt: float, key: str) -> str | None:
    """What is wrong with a sample rate (``key``'s, Hz; 0: continuous) at the step ``dt``: its
    period must be a whole number of steps, at least one (None: nothing)."""
    if rate_hz == 0:
        return None
    steps = 1.0 / (rate_hz * dt)
    if steps < 1.0 - 1e-9 or abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
        return (
            f"{key}: expected a rate whose period is a whole number of sim.dt steps "
            f"({dt:g} s) and at most 1/sim.dt, got {rate_hz:g} Hz ({steps:.6g} steps)"
        )
    return None


def _whole(x: float, key: str, what: str) -> None:
    if abs(x - round(x)) > 1e-6 * max(1.0, abs(x)) or round(x) < 1:
        raise ValueError(f"{key}: expected {what}, got a ratio of {x:.6g}")
