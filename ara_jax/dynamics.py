"""Public namespace of the arm's dynamics (see :mod:`ara_jax.model.dynamics`)."""

from .model.dynamics import base_torques as base_torques
from .model.dynamics import bias as bias
from .model.dynamics import energy as energy
from .model.dynamics import external_torque as external_torque
from .model.dynamics import forward_dynamics as forward_dynamics
from .model.dynamics import inverse_dynamics as inverse_dynamics
from .model.dynamics import kinetic_energy as kinetic_energy
from .model.dynamics import mcg as mcg
from .model.dynamics import mcg_lagrangian as mcg_lagrangian
from .model.dynamics import mcg_scalars as mcg_scalars
from .model.dynamics import potential_energy as potential_energy
from .model.dynamics import solve2 as solve2
from .model.plants import lumped_from_physical as lumped_from_physical
