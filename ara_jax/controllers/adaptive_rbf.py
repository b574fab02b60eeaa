"""Adaptive RBF neural-network controller (READING.md §5, Eqs. 45-47).

Gaussian RBF networks estimate M, C and G element by element (Ge, Lee & Harris 1998):
``M_hat_kj = W_M,kj . xi_M(q)``, ``C_hat_kj = W_C,kj . xi_C([q; dq])``,
``G_hat_k = W_G,k . xi_G(q)``;
``tau = M_hat ddq_r + C_hat dq_r + G_hat + Kp r + Ki int r dt + K sgn(r)``; the weights adapt as
``dW_M,kj = Gamma_M,k xi_M ddq_r,j r_k``, ``dW_C,kj = Gamma_C,k xi_C dq_r,j r_k``,
``dW_G,k = Gamma_G,k xi_G r_k`` (read with the Lyapunov function of Eq. 48).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..rbf.basis import GaussianBasis
from .base import AbstractController, ControllerState, RBFWeights, sliding_terms
from .sign import AbstractSign

__all__ = ["AdaptiveRBFController"]


class AdaptiveRBFController(AbstractController):
    """The paper's adaptive controller. Gains are 2-vectors; ``gamma_*`` (2,) per output row k.

    ``basis_M`` and ``basis_G`` take q (2 inputs), ``basis_C`` takes [q; dq] (4 inputs); their node
    counts are static sizes.
    """

    Kp: Float[Array, 2]
    Ki: Float[Array, 2]
    K: Float[Array, 2]
    mu: Float[Array, 2]
    gamma_M: Float[Array, 2]
    gamma_C: Float[Array, 2]
    gamma_G: Float[Array, 2]
    basis_M: GaussianBasis
    basis_C: GaussianBasis
    basis_G: GaussianBasis
    sign: AbstractSign

    def init(self, dtype=None):
        dtype = dtype or jnp.result_type(self.Kp)
        nM, nC, nG = self.basis_M.nodes, self.basis_C.nodes, self.basis_G.nodes
        W = RBFWeights(
            W_M=jnp.zeros((2, 2, nM), dtype),
            W_C=jnp.zeros((2, 2, nC), dtype),
            W_G=jnp.zeros((2, nG), dtype),
        )
        return ControllerState(z=jnp.zeros(2, dtype), W=W)

    def _features(self, q, dq):
        return self.basis_M(q), self.basis_C(jnp.concatenate([q, dq])), self.basis_G(q)

    @staticmethod
    def _apply(W: RBFWeights, xM, xC, xG):
        M_hat = jnp.sum(W.W_M * xM, axis=-1)  # (2, 2); sums, not dots, so vmap fuses them
        C_hat = jnp.sum(W.W_C * xC, axis=-1)
        G_hat = jnp.sum(W.W_G * xG, axis=-1)
        return M_hat, C_hat, G_hat

    def __call__(self, t, q, dq, ref, state):
        s = sliding_terms(self.mu, q, dq, ref)
        xM, xC, xG = self._features(q, dq)
        M_hat, C_hat, G_hat = self._apply(state.W, xM, xC, xG)
        a, v = s.ddq_r, s.dq_r
        model = jnp.stack(
            [
                M_hat[0, 0] * a[0] + M_hat[0, 1] * a[1] + C_hat[0, 0] * v[0] + C_hat[0, 1] * v[1],
                M_hat[1, 0] * a[0] + M_hat[1, 1] * a[1] + C_hat[1, 0] * v[0] + C_hat[1, 1] * v[1],
            ]
        )
        tau = model + G_hat + self.Kp * s.r + self.Ki * state.z + self.K * self.sign(s.r)
        dW = RBFWeights(
            W_M=(self.gamma_M * s.r)[:, None, None] * a[None, :, None] * xM,  # Eq. 45
            W_C=(self.gamma_C * s.r)[:, None, None] * v[None, :, None] * xC,  # Eq. 46
            W_G=(self.gamma_G * s.r)[:, None] * xG,  # Eq. 47
        )
        return tau, ControllerState(z=s.r, W=dW)

    def estimates(self, q, dq, state):
        return self._apply(state.W, *self._features(q, dq))

    @property
    def integral_gain(self):
        return self.Ki

    @property
    def sliding_gain(self):
        return self.mu
