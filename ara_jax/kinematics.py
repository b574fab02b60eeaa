"""Public namespace of the arm's kinematics (see :mod:`ara_jax.model.kinematics`)."""

from .model.kinematics import *  # noqa: F403
from .model.kinematics import __all__ as __all__  # noqa: F401
