"""The disturbance on the joints: friction and a wrench at the end effector (paper section 7)."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
from jaxtyping import Array, Float

__all__ = ["Disturbance"]


class Disturbance(eqx.Module):
    """``tau_ext = coulomb sgn(dq) + viscous dq + J_e^T wrench`` (section 7, Eqs. 19-20).

    ``coulomb`` (2,) N m; ``viscous`` (2,) N m s/rad; ``wrench`` (6,) [F (N); M (N m)] that the end
    effector exerts on the held object, earth frame; ``sign`` the friction's sign function (exact
    by default, as in the paper; smooth for gradient studies).
    """

    coulomb: Float[Array, 2]
    viscous: Float[Array, 2]
    wrench: Float[Array, 6]
    sign: Callable[[Array], Array]  # an ara_jax.control sign function (AbstractSign)
