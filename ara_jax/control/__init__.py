"""Control: the sign and anti-windup strategies, the Gaussian RBF basis, and the controllers
(robust sliding mode, adaptive RBF, baselines) behind one interface."""

from .adaptive_rbf import AdaptiveRBFController as AdaptiveRBFController
from .base import AbstractController as AbstractController
from .base import ControllerState as ControllerState
from .base import RBFWeights as RBFWeights
from .base import Reference as Reference
from .baselines import ComputedTorqueController as ComputedTorqueController
from .baselines import PDGravityController as PDGravityController
from .basis import GaussianBasis as GaussianBasis
from .robust import RobustController as RobustController
from .sign import AbstractSign as AbstractSign
from .sign import ExactSign as ExactSign
from .sign import SatSign as SatSign
from .sign import TanhSign as TanhSign
from .sign import make_sign as make_sign
