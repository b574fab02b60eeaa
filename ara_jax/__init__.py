"""ara-jax: adaptive robust control of an aerial robot arm, in JAX.

Importing ara_jax enables JAX's 64-bit mode once, for the whole process: float32 and float64
programs then share the process, each array built with an explicit dtype (``sim.precision``
chooses which; nothing switches the mode later).
"""

# ruff: noqa: E402 - x64 is enabled before any module of the package builds an array
import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import presets as presets
from ._errors import AraError as AraError
from ._errors import ConfigError as ConfigError
from ._errors import ParameterError as ParameterError
from ._version import __version__ as __version__
from .config import build_scenario as build_scenario
from .config.gains import load_gains as load_gains
from .config.load import load_config as load_config
from .config.load import run as run
from .controllers import AdaptiveRBFController as AdaptiveRBFController
from .controllers import ComputedTorqueController as ComputedTorqueController
from .controllers import ExactSign as ExactSign
from .controllers import PDGravityController as PDGravityController
from .controllers import RobustController as RobustController
from .controllers import SatSign as SatSign
from .controllers import TanhSign as TanhSign
from .model import AbstractPlant as AbstractPlant
from .model import BaseMotion as BaseMotion
from .model import LumpedArm as LumpedArm
from .model import PhysicalArm as PhysicalArm
from .model import dynamics as dynamics
from .model import kinematics as kinematics
from .model import lumped_arm as lumped_arm
from .model import physical_arm as physical_arm
from .simulation import AbstractAdjoint as AbstractAdjoint
from .simulation import CheckpointAdjoint as CheckpointAdjoint
from .simulation import DiscreteAdjoint as DiscreteAdjoint
from .simulation import Scenario as Scenario
from .simulation import SimSettings as SimSettings
from .simulation import simulate as simulate
from .simulation import simulate_batch as simulate_batch
from .simulation import simulate_trajectory as simulate_trajectory
