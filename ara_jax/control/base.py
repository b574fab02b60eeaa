"""The controller interface: pure functions with explicit state (like optax's init/update).

A controller maps ``(t, q, dq, reference, state)`` to the joint torque and the time derivative of
its own state (the integral of r and, for the adaptive one, the RBF weights). The closed loop
integrates that derivative (continuous control) or applies it once per sample (sampled control).

Each controller's arithmetic is written once, on scalars (:meth:`AbstractController.scalar_call`):
under ``vmap`` every scalar becomes one contiguous batch vector, which XLA fuses into a few SIMD
loops (about 3x faster on CPU than the same equations on small arrays, measured in
docs/benchmarks.md). ``__call__`` is the array view of the same code.
"""

from __future__ import annotations

import abc
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..model.dynamics import mcg_scalars
from ..model.plants import AbstractPlant

__all__ = [
    "AbstractController",
    "ControllerState",
    "RBFWeights",
    "Reference",
    "sliding_scalars",
    "model_terms_scalar",
    "flatten_scalars",
    "unflatten_scalars",
]


class Reference(NamedTuple):
    """Desired joint trajectory at one instant: ``qd, dqd, ddqd``, each (2,) (or 2-tuples)."""

    qd: Float[Array, 2]
    dqd: Float[Array, 2]
    ddqd: Float[Array, 2]


class RBFWeights(NamedTuple):
    """Output weights of the RBF estimates: ``W_M`` (2, 2, n), ``W_C`` (2, 2, n), ``W_G`` (2, n)."""

    W_M: Float[Array, "2 2 nM"]
    W_C: Float[Array, "2 2 nC"]
    W_G: Float[Array, "2 nG"]


class ControllerState(NamedTuple):
    """``z``: the integral of r (2,), rad s; ``W``: RBF weights or None."""

    z: Float[Array, 2]
    W: RBFWeights | None


def flatten_scalars(tree) -> tuple:
    """Every element of every leaf, in C order, as a tuple of 0-d arrays."""
    out = []
    for leaf in jax.tree_util.tree_leaves(tree):
        flat = jnp.reshape(leaf, (-1,))
        out.extend(flat[i] for i in range(flat.shape[0]))
    return tuple(out)


def unflatten_scalars(flat, template):
    """Inverse of :func:`flatten_scalars` for a tree shaped like ``template``."""
    leaves, treedef = jax.tree_util.tree_flatten(template)
    out, i = [], 0
    for leaf in leaves:
        k = int(np.prod(np.shape(leaf)))
        out.append(jnp.reshape(jnp.stack(flat[i : i + k]), np.shape(leaf)))
        i += k
    return jax.tree_util.tree_unflatten(treedef, out)


class SlidingTerms(NamedTuple):
    e: Array
    de: Array
    r: Array
    dq_r: Array
    ddq_r: Array


def sliding_scalars(mu, q, dq, ref) -> SlidingTerms:
    """Sliding terms (Eqs. 29-31) on 2-tuples of scalars; each field a 2-tuple:
    ``e = q_d - q``, ``r = de + mu e``, ``dq_r = dq_d + mu e``, ``ddq_r = ddq_d + mu de``."""
    qd, dqd, ddqd = ref
    e = tuple(qd[k] - q[k] for k in range(2))
    de = tuple(dqd[k] - dq[k] for k in range(2))
    r = tuple(de[k] + mu[k] * e[k] for k in range(2))
    v = tuple(dqd[k] + mu[k] * e[k] for k in range(2))
    a = tuple(ddqd[k] + mu[k] * de[k] for k in range(2))
    return SlidingTerms(e, de, r, v, a)


def model_terms_scalar(model: AbstractPlant, q, dq, a, v):
    """``M_c a + C_c v + G_c`` of a plant model at ``(q, dq)`` on 2-tuples; returns a 2-tuple."""
    (M11, M12, M22, _, _, G1, G2), (C11, C12, C21) = mcg_scalars(
        model.lumped_p(), model.gravity, q[0], q[1], dq[0], dq[1]
    )
    t1 = M11 * a[0] + M12 * a[1] + C11 * v[0] + C12 * v[1] + G1
    t2 = M12 * a[0] + M22 * a[1] + C21 * v[0] + G2
    return t1, t2


def _pair(x) -> tuple:
    return (x[0], x[1])


class AbstractController(eqx.Module):
    """Swappable controller. Concrete controllers are final and implement the scalar core.

    Its state is a PyTree of the controller's choosing (:meth:`init`; :class:`ControllerState`
    for the paper's kinds, ``PIDState`` for the PID), flattened into the loop's scalars."""

    @abc.abstractmethod
    def init(self, dtype=None):
        """Initial controller state (a PyTree of arrays: zero integral, zero RBF weights...)."""

    @abc.abstractmethod
    def scalar_call(self, t, q, dq, ref, s):
        """The controller on scalars: ``q, dq`` 2-tuples, ``ref`` (qd, dqd, ddqd) of 2-tuples,
        ``s`` the flat state (:func:`flatten_scalars` of :meth:`init`). Returns ``(tau, ds)``:
        a 2-tuple of torques (N m) and the flat time derivative of the state."""

    @abc.abstractmethod
    def estimates(self, q, dq, state: ControllerState):
        """The controller's model ``(M_hat (2, 2), C_hat (2, 2), G_hat (2,))`` at this state."""

    def __call__(self, t, q, dq, ref: Reference, state: ControllerState):
        """Array view: ``(tau (2,), dstate)`` with ``dstate`` shaped like ``state``."""
        r = (_pair(ref.qd), _pair(ref.dqd), _pair(ref.ddqd))
        tau, ds = self.scalar_call(t, _pair(q), _pair(dq), r, flatten_scalars(state))
        return jnp.stack(tau), unflatten_scalars(ds, state)

    def integral_rate(self, ds, tau_cmd, tau_lim):
        """The flat state derivative ``ds`` of :meth:`scalar_call` once the actuator has limited
        the command ``tau_cmd`` to ``tau_lim`` (2-tuples, N m): controllers with an integral of r
        apply their anti-windup strategy to it; the others return ``ds`` unchanged."""
        return ds

    def integral_state(self, state):
        """The integral term's state (2,) of ``state``, for the Lyapunov diagnostic (its
        ``z``; zero where the state has none)."""
        z = getattr(state, "z", None)
        return jnp.zeros(2) if z is None else z

    def adapted_weights(self, state) -> list:
        """The adapted weights of ``state`` (its ``W``'s leaves; none where it has none), for
        the weight-norm diagnostic."""
        return jax.tree_util.tree_leaves(getattr(state, "W", None))

    @property
    def integral_gain(self):
        """``Ki`` (2,), for the Lyapunov diagnostic; zero where the controller has none."""
        return jnp.zeros(2)

    @property
    def sliding_gain(self):
        """``mu`` (2,) defining r, for the Lyapunov diagnostic."""
        return jnp.ones(2)
