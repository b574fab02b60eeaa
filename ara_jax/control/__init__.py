"""Control: the sign and anti-windup strategies, the networks' bases (``basis.BASIS_KINDS``:
the paper's Gaussians, the learned MLP), and the controllers (robust sliding mode, adaptive RBF,
baselines) behind one interface. Each controller kind is one module with its parameters;
importing it here registers it (``kinds.CONTROLLER_KINDS``). The
flight controllers of a free base are kinds too (``flight.FLIGHT_KINDS``): the geometric and the
open-loop ones in ``flight.py``, the cascaded one (PX4's structure) in its own module."""

from .adaptive_rbf import AdaptiveRBFController as AdaptiveRBFController
from .adaptive_rbf import AdaptiveRBFParams as AdaptiveRBFParams
from .base import AbstractController as AbstractController
from .base import ControllerState as ControllerState
from .base import RBFWeights as RBFWeights
from .base import Reference as Reference
from .baselines import ComputedTorqueController as ComputedTorqueController
from .baselines import ComputedTorqueParams as ComputedTorqueParams
from .baselines import PDGravityController as PDGravityController
from .baselines import PDParams as PDParams
from .basis import BASIS_KINDS as BASIS_KINDS
from .basis import AbstractBasis as AbstractBasis
from .basis import GaussianBasis as GaussianBasis
from .cascaded import CascadedFlight as CascadedFlight
from .cascaded import CascadedFlightParams as CascadedFlightParams
from .kinds import CONTROLLER_KINDS as CONTROLLER_KINDS
from .kinds import AbstractControllerParams as AbstractControllerParams
from .open_loop import OpenLoopController as OpenLoopController
from .open_loop import OpenLoopParams as OpenLoopParams
from .pid import PIDController as PIDController
from .pid import PIDParams as PIDParams
from .robust import RobustController as RobustController
from .robust import RobustParams as RobustParams
from .sign import AbstractSign as AbstractSign
from .sign import ExactSign as ExactSign
from .sign import SatSign as SatSign
from .sign import TanhSign as TanhSign
from .sign import make_sign as make_sign

__all__ = [
    "AdaptiveRBFController",
    "AdaptiveRBFParams",
    "AbstractController",
    "ControllerState",
    "RBFWeights",
    "CascadedFlight",
    "CascadedFlightParams",
    "Reference",
    "ComputedTorqueController",
    "ComputedTorqueParams",
    "PDGravityController",
    "PDParams",
    "AbstractBasis",
    "BASIS_KINDS",
    "GaussianBasis",
    "CONTROLLER_KINDS",
    "AbstractControllerParams",
    "OpenLoopController",
    "OpenLoopParams",
    "PIDController",
    "PIDParams",
    "RobustController",
    "RobustParams",
    "AbstractSign",
    "ExactSign",
    "SatSign",
    "TanhSign",
    "make_sign",
]
