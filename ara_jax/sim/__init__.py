"""Closed-loop simulation on diffrax."""

from ..control.reference import SineReference as SineReference
from ..model.base import HoverMotion as HoverMotion
from ..model.disturbance import Disturbance as Disturbance
from .adjoint import fixed_step_loop as fixed_step_loop
from .adjoints import AbstractAdjoint as AbstractAdjoint
from .adjoints import CheckpointAdjoint as CheckpointAdjoint
from .adjoints import DiscreteAdjoint as DiscreteAdjoint
from .adjoints import simulate_batch as simulate_batch
from .closed_loop import LoopState as LoopState
from .closed_loop import required_torque as required_torque
from .closed_loop import vector_field as vector_field
from .hardware import Actuator as Actuator
from .hardware import Sensor as Sensor
from .loops import LOOPS as LOOPS
from .loops import AbstractLoop as AbstractLoop
from .loops import CoupledLoop as CoupledLoop
from .loops import PrescribedLoop as PrescribedLoop
from .loops import loop_of as loop_of
from .scenario import Scenario as Scenario
from .simulate import DIAGNOSTIC_NAMES as DIAGNOSTIC_NAMES
from .simulate import METRIC_NAMES as METRIC_NAMES
from .simulate import PRECISIONS as PRECISIONS
from .simulate import Metrics as Metrics
from .simulate import SimOutput as SimOutput
from .simulate import SimSettings as SimSettings
from .simulate import Trajectory as Trajectory
from .simulate import reference_peak_torque as reference_peak_torque
from .simulate import simulate as simulate
from .simulate import simulate_diffeqsolve as simulate_diffeqsolve
from .simulate import simulate_trajectory as simulate_trajectory
from .solvers import Compensated as Compensated
from .solvers import LeanEuler as LeanEuler
from .solvers import LeanHeun as LeanHeun
from .solvers import LeanRK4 as LeanRK4

__all__ = [
    "SineReference",
    "HoverMotion",
    "Disturbance",
    "fixed_step_loop",
    "LoopState",
    "required_torque",
    "vector_field",
    "Actuator",
    "Sensor",
    "Scenario",
    "DIAGNOSTIC_NAMES",
    "METRIC_NAMES",
    "PRECISIONS",
    "AbstractAdjoint",
    "CheckpointAdjoint",
    "DiscreteAdjoint",
    "Metrics",
    "SimOutput",
    "SimSettings",
    "Trajectory",
    "reference_peak_torque",
    "simulate",
    "simulate_batch",
    "simulate_diffeqsolve",
    "simulate_trajectory",
    "AbstractLoop",
    "PrescribedLoop",
    "CoupledLoop",
    "LOOPS",
    "loop_of",
    "Compensated",
    "LeanEuler",
    "LeanHeun",
    "LeanRK4",
]
