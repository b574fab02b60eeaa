"""The loop that runs each base kind, behind one interface.

A base kind (``base.motion``, :data:`~ara_jax.model.base.BASE_KINDS`) names the loop that runs
it (its ``loop`` attribute); :func:`loop_of` gives that loop for a scenario's parameter tree.
A loop builds a lane's scenario from the tree (:meth:`AbstractLoop.build`), runs it to a
sweep's metrics and status (:meth:`~AbstractLoop.outcome`) or to its saved samples
(:meth:`~AbstractLoop.samples`), says what following the reference demands of the hardware
(:meth:`~AbstractLoop.demand`), and declares its metrics' names in results.csv's order and
whether reverse mode goes through it. The sweeps, the envelope and the tuner call these and
never ask which base they run.

- :class:`PrescribedLoop`: the arm on a base whose motion is given (fixed, hover): the closed
  loop of :mod:`~ara_jax.sim.simulate`.
- :class:`CoupledLoop`: the whole robot, the body flying under its rotors and flight controller:
  :mod:`~ara_jax.sim.free_flight`.

Each method is written for one scenario (a traced tree: a sweep's lane); batch with ``vmap``.
"""

from __future__ import annotations

import abc
import math
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from ..model.floating import total_mass
from .free_flight import free_outcome, reference_peaks
from .free_metrics import FREE_SWEEP_METRICS
from .params import ScenarioParams, build, build_free
from .simulate import METRIC_NAMES, SimSettings, reference_peak_torque, simulate_trajectory

__all__ = ["AbstractLoop", "PrescribedLoop", "CoupledLoop", "LOOPS", "loop_of", "wind_factor"]

#: The status entries of :meth:`AbstractLoop.outcome` besides its metrics.
STATUS_KEYS = ("diverged", "t_diverged", "nonfinite")


class AbstractLoop(eqx.Module):
    """The loop of a base kind: how one scenario of its parameter tree is built and run."""

    #: The name a base kind's ``loop`` attribute gives.
    name: ClassVar[str]
    #: Its metrics per scenario, in results.csv's order.
    metric_names: ClassVar[tuple[str, ...]]
    #: Whether reverse mode differentiates it (through an adjoint of the loop); where not, the
    #: tuner's gradients are forward mode.
    reverse_mode: ClassVar[bool]
    #: The unit of the tuner's tracking term on it (the joints' squared error, or the end
    #: effector's, integrated over time).
    tracking_unit: ClassVar[str]
    #: Whether the tuner's loss on it reads the saved samples (every ``sim.save_dt``) rather
    #: than the metrics the loop accumulates at every step (then it saves none while tuning).
    loss_reads_samples: ClassVar[bool]
    #: Scenarios per group of the sweep's kernel (``batch/run.py``: each group one ``vmap``
    #: of the loop, the groups mapped one after another): the width at which one group's
    #: compiled loop ran fastest under the command's XLA options for the loop's programs
    #: (``app/_xla.py``; docs/benchmarks.md, docs/free_flight.md §8).
    group_lanes: ClassVar[int]
    #: Whether it runs the arm alone on a base whose motion is given, so that what is fitted
    #: or exported of the arm is all of the loop (``ara-jax identify`` fits its parameters,
    #: ``ara-jax export-c`` writes its controller).
    arm_alone: ClassVar[bool]

    @abc.abstractmethod
    def build(self, params: ScenarioParams, dtype):
        """The scenario of ``params``, every array in ``dtype`` (traceable)."""

    @abc.abstractmethod
    def outcome(self, params: ScenarioParams, settings: SimSettings, dtype) -> dict:
        """One scenario's sweep entries: every :attr:`metric_names` entry (NaN where the run
        diverged, for a free base) and ``diverged``, ``t_diverged`` and ``nonfinite``."""

    @abc.abstractmethod
    def samples(self, params: ScenarioParams, settings: SimSettings, dtype) -> dict:
        """One scenario's saved samples (every ``settings.save_dt``), a dict of arrays with
        ``t`` first."""

    @abc.abstractmethod
    def demand(self, params: ScenarioParams, settings: SimSettings, dtype):
        """``(demand (m,), limit (m,))``: the peaks over ``[0, t_final]`` that following the
        reference demands of the hardware (each joint's torque in N m, then each rotor's thrust
        in N where there are rotors) and their limits (+inf where none is set)."""


def _torque_limit(params: ScenarioParams, torque, dtype):
    act = params.actuator
    if act is None or act.tau_max is None:
        return jnp.full_like(torque, jnp.asarray(math.inf, dtype))
    return jnp.asarray(act.tau_max, dtype) * jnp.ones_like(torque)


class PrescribedLoop(AbstractLoop):
    """The arm on a base whose motion is prescribed (:func:`~.simulate.simulate_trajectory`)."""

    name: ClassVar[str] = "prescribed"
    metric_names: ClassVar[tuple[str, ...]] = METRIC_NAMES
    reverse_mode: ClassVar[bool] = True
    tracking_unit: ClassVar[str] = "rad^2 s"
    loss_reads_samples: ClassVar[bool] = False
    # 64 float64 lanes with 512-bit vectors made LLVM take over 20 GB to compile the group's
    # loop under the small-loop option (128 or 32: 0.4 GB)
    group_lanes: ClassVar[int] = 128
    arm_alone: ClassVar[bool] = True

    def build(self, params, dtype):
        return build(params, dtype)

    def outcome(self, params, settings, dtype):
        return simulate_trajectory(self.build(params, dtype), settings, False).metrics

    def samples(self, params, settings, dtype):
        sc = self.build(params, dtype)
        return simulate_trajectory(sc, settings, True).trajectory._asdict()

    def demand(self, params, settings, dtype):
        torque = reference_peak_torque(self.build(params, dtype), settings)
        return torque, _torque_limit(params, torque, dtype)


def wind_factor(sc):
    """How much more thrust a free base needs to hold its place in its wind than in still air:
    ``|f| / W``, with ``W`` the robot's weight and ``f`` the force the rotors must make at the
    wind's strongest (its steady force plus the gust's amplitude, per earth axis): ``W`` less
    the wind's upward push, vertically, and the wind's horizontal force, which the body meets by
    leaning into it. Every rotor's share of the thrust scales with it (the body tilted, the
    moments the same)."""
    w = sc.wind
    weight = total_mass(sc.robot) * sc.robot.g
    horizontal = jnp.sqrt(jnp.sum((jnp.abs(w.force[:2]) + jnp.abs(w.gust_amplitude[:2])) ** 2))
    vertical = weight - w.force[2] + jnp.abs(w.gust_amplitude[2])
    return jnp.sqrt(vertical**2 + horizontal**2) / weight


class CoupledLoop(AbstractLoop):
    """The whole robot: the body in flight under its rotors and flight controller, coupled with the
    arm (:func:`~.free_flight.free_outcome`). No adjoint: forward mode only."""

    name: ClassVar[str] = "coupled"
    metric_names: ClassVar[tuple[str, ...]] = FREE_SWEEP_METRICS
    reverse_mode: ClassVar[bool] = False
    tracking_unit: ClassVar[str] = "m^2 s"
    loss_reads_samples: ClassVar[bool] = True
    # one group's step, a few thousand scalars, stays in the core's caches at 64 float64
    # lanes: under the sweep's options 1.28e6 trajectory-steps/s on both cores against 1.01e6
    # at 32 lanes, and 1.34e6 at 128 with a 37 s compile (an interleaved run with the exp
    # rewritten too, docs/free_flight.md §8)
    group_lanes: ClassVar[int] = 64
    arm_alone: ClassVar[bool] = False

    def build(self, params, dtype):
        return build_free(params, dtype)

    def _run(self, params, settings, dtype):
        sc = self.build(params, dtype)
        sc = eqx.tree_at(lambda s: s.plant, sc, None)  # trajectory.csv's diagnostics only
        return free_outcome(sc, settings)

    def outcome(self, params, settings, dtype):
        m, _ = self._run(params, settings, dtype)
        bad = m["diverged"] > 0
        out = {k: jnp.where(bad, jnp.nan, v) for k, v in m.items() if k not in STATUS_KEYS}
        return {**out, "diverged": bad, "t_diverged": m["t_diverged"], "nonfinite": m["nonfinite"]}

    def samples(self, params, settings, dtype):
        st = self._run(params, settings, dtype)[1]
        s = st.state
        return {"t": st.t, "base_p": s.p, "base_quat": s.quat, "base_v": s.v, "base_w": s.w,
                "q": s.q, "dq": s.dq, "thrust": st.thrust, "thrust_cmd": st.thrust_cmd,
                "tau": st.tau}  # fmt: skip

    def demand(self, params, settings, dtype):
        sc = self.build(params, dtype)
        torque, thrust = reference_peaks(sc, settings.t_final)
        thrust = thrust * wind_factor(sc)
        limit = jnp.concatenate([_torque_limit(params, torque, dtype), sc.thrust_max])
        return jnp.concatenate([torque, thrust]), limit


#: The loops by the name a base kind's ``loop`` gives.
LOOPS: dict[str, AbstractLoop] = {cls.name: cls() for cls in (PrescribedLoop, CoupledLoop)}


def loop_of(params: ScenarioParams) -> AbstractLoop:
    """The loop that runs ``params``' base kind (its ``loop`` attribute)."""
    return LOOPS[params.base.loop]
