"""ara-jax: adaptive robust control of an aerial robot arm, in JAX.

Importing ara_jax changes no process-wide setting. Every array is built with an explicit dtype
(``sim.precision`` chooses which); a float64 run turns JAX's 64-bit mode on where it starts
(``ara_jax._x64``), and the ``ara-jax`` command turns it on at its start.

The names below are loaded when first used (PEP 562): ``import ara_jax`` imports neither JAX
nor NumPy, so the ``ara-jax`` command takes Ctrl-C its own way from its first instant
(``app/_interrupt.py``); ``from ara_jax import run`` and ``ara_jax.run`` work as ever, and
``help(ara_jax)`` lists them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ._errors import AraError as AraError
from ._errors import ConfigError as ConfigError
from ._errors import ParameterError as ParameterError
from ._version import __version__ as __version__

if TYPE_CHECKING:  # what editors and type checkers read
    from .app.run import run as run
    from .app.sweep import run_sweep as run_sweep
    from .config import build_free_scenario as build_free_scenario
    from .config import build_scenario as build_scenario
    from .config import params_from_config as params_from_config
    from .config import sim_settings as sim_settings
    from .config.gains import load_gains as load_gains
    from .config.load import load_config as load_config
    from .config.sweep import parse_sweep as parse_sweep
    from .control import AdaptiveRBFController as AdaptiveRBFController
    from .control import ComputedTorqueController as ComputedTorqueController
    from .control import ExactSign as ExactSign
    from .control import PDGravityController as PDGravityController
    from .control import PIDController as PIDController
    from .control import RobustController as RobustController
    from .control import SatSign as SatSign
    from .control import TanhSign as TanhSign
    from .model import AbstractPlant as AbstractPlant
    from .model import BaseMotion as BaseMotion
    from .model import LumpedArm as LumpedArm
    from .model import PhysicalArm as PhysicalArm
    from .model import dynamics as dynamics
    from .model import kinematics as kinematics
    from .model import lumped_arm as lumped_arm
    from .model import physical_arm as physical_arm
    from .model import presets as presets
    from .sim import AbstractAdjoint as AbstractAdjoint
    from .sim import CheckpointAdjoint as CheckpointAdjoint
    from .sim import DiscreteAdjoint as DiscreteAdjoint
    from .sim import Scenario as Scenario
    from .sim import SimSettings as SimSettings
    from .sim import simulate as simulate
    from .sim import simulate_batch as simulate_batch
    from .sim import simulate_trajectory as simulate_trajectory
    from .sim.free_flight import FreeFlightScenario as FreeFlightScenario
    from .sim.free_flight import simulate_free as simulate_free
    from .sim.free_metrics import free_metrics as free_metrics
    from .sim.params import Accessor as Accessor
    from .sim.params import ScenarioParams as ScenarioParams
    from .sim.params import build as build

#: Each lazily loaded name: (module under ara_jax, attribute).
_LAZY = {
    "run": ("app.run", "run"),
    "run_sweep": ("app.sweep", "run_sweep"),
    "build_scenario": ("config", "build_scenario"),
    "build_free_scenario": ("config", "build_free_scenario"),
    "sim_settings": ("config", "sim_settings"),
    "params_from_config": ("config", "params_from_config"),
    "load_gains": ("config.gains", "load_gains"),
    "load_config": ("config.load", "load_config"),
    "parse_sweep": ("config.sweep", "parse_sweep"),
    "AdaptiveRBFController": ("control", "AdaptiveRBFController"),
    "ComputedTorqueController": ("control", "ComputedTorqueController"),
    "ExactSign": ("control", "ExactSign"),
    "PDGravityController": ("control", "PDGravityController"),
    "PIDController": ("control", "PIDController"),
    "RobustController": ("control", "RobustController"),
    "SatSign": ("control", "SatSign"),
    "TanhSign": ("control", "TanhSign"),
    "AbstractPlant": ("model", "AbstractPlant"),
    "BaseMotion": ("model", "BaseMotion"),
    "LumpedArm": ("model", "LumpedArm"),
    "PhysicalArm": ("model", "PhysicalArm"),
    "dynamics": ("model", "dynamics"),
    "kinematics": ("model", "kinematics"),
    "lumped_arm": ("model", "lumped_arm"),
    "physical_arm": ("model", "physical_arm"),
    "presets": ("model", "presets"),
    "AbstractAdjoint": ("sim", "AbstractAdjoint"),
    "CheckpointAdjoint": ("sim", "CheckpointAdjoint"),
    "DiscreteAdjoint": ("sim", "DiscreteAdjoint"),
    "Scenario": ("sim", "Scenario"),
    "SimSettings": ("sim", "SimSettings"),
    "simulate": ("sim", "simulate"),
    "simulate_batch": ("sim", "simulate_batch"),
    "simulate_trajectory": ("sim", "simulate_trajectory"),
    "FreeFlightScenario": ("sim.free_flight", "FreeFlightScenario"),
    "simulate_free": ("sim.free_flight", "simulate_free"),
    "free_metrics": ("sim.free_metrics", "free_metrics"),
    "Accessor": ("sim.params", "Accessor"),
    "ScenarioParams": ("sim.params", "ScenarioParams"),
    "build": ("sim.params", "build"),
}

#: The package face: what `help(ara_jax)` and editors list.
__all__ = [
    "AraError",
    "ConfigError",
    "ParameterError",
    "__version__",
    "run",
    "run_sweep",
    "build_scenario",
    "build_free_scenario",
    "params_from_config",
    "sim_settings",
    "load_gains",
    "load_config",
    "parse_sweep",
    "AdaptiveRBFController",
    "ComputedTorqueController",
    "ExactSign",
    "PDGravityController",
    "PIDController",
    "RobustController",
    "SatSign",
    "TanhSign",
    "AbstractPlant",
    "BaseMotion",
    "LumpedArm",
    "PhysicalArm",
    "dynamics",
    "kinematics",
    "lumped_arm",
    "physical_arm",
    "presets",
    "AbstractAdjoint",
    "CheckpointAdjoint",
    "DiscreteAdjoint",
    "Scenario",
    "SimSettings",
    "simulate",
    "simulate_batch",
    "simulate_trajectory",
    "FreeFlightScenario",
    "simulate_free",
    "free_metrics",
    "Accessor",
    "ScenarioParams",
    "build",
]


#: The subpackages, reachable as attributes (``ara_jax.sim.simulate``) as when they were imported
#: eagerly.
_SUBPACKAGES = ("app", "batch", "config", "control", "io", "model", "sim", "tune")


def __getattr__(name: str):
    if name in _LAZY:
        module, attr = _LAZY[name]
        mod = importlib.import_module(f".{module}", __name__)
        try:
            value = getattr(mod, attr)
        except AttributeError:  # a module of the subpackage that it does not import itself
            value = importlib.import_module(f".{module}.{attr}", __name__)
        globals()[name] = value  # the next lookup is a plain one
        return value
    if name in _SUBPACKAGES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'ara_jax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
