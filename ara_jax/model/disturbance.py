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

    def friction(self, dq, k: int | None = None):
        """``coulomb sgn(dq) + viscous dq`` (N m): of the joints' velocities ``dq`` (2,), or of
        joint ``k``'s scalar velocity. The one statement of the friction law."""
        c, b = (self.coulomb, self.viscous) if k is None else (self.coulomb[k], self.viscous[k])
        return c * self.sign(dq) + b * dq
