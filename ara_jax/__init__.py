"""ara-jax: adaptive robust control of an aerial robot arm, in JAX."""

__version__ = "0.1.0"

from . import dynamics as dynamics
from . import kinematics as kinematics
from . import presets as presets
from ._errors import AraError as AraError
from ._errors import ConfigError as ConfigError
from ._errors import ParameterError as ParameterError
from .model import AbstractPlant as AbstractPlant
from .model import BaseMotion as BaseMotion
from .model import LumpedArm as LumpedArm
from .model import PhysicalArm as PhysicalArm
from .model import lumped_arm as lumped_arm
from .model import physical_arm as physical_arm
