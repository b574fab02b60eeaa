"""ara-jax: adaptive robust control of an aerial robot arm, in JAX.

Importing ara_jax enables JAX's 64-bit mode once, for the whole process: float32 and float64
programs then share the process, each array built with an explicit dtype (``sim.precision``
chooses which; nothing switches the mode later).
"""

# ruff: noqa: E402 - x64 is enabled before any module of the package builds an array
import jax as _jax

_jax.config.update("jax_enable_x64", True)

from ._errors import AraError as AraError
from ._errors import ConfigError as ConfigError
from ._errors import ParameterError as ParameterError
from ._version import __version__ as __version__
from .app.sweep import run_sweep as run_sweep
from .config import build_scenario as build_scenario
from .config import params_from_config as params_from_config
from .config.gains import load_gains as load_gains
from .config.load import load_config as load_config
from .config.load import run as run
from .config.sweep import parse_sweep as parse_sweep
from .control import AdaptiveRBFController as AdaptiveRBFController
from .control import ComputedTorqueController as ComputedTorqueController
from .control import ExactSign as ExactSign
from .control import PDGravityController as PDGravityController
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
from .sim.params import Accessor as Accessor
from .sim.params import ScenarioParams as ScenarioParams
from .sim.params import build as build
