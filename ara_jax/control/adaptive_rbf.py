"""Adaptive RBF neural-network controller (docs/paper.md §5, Eqs. 45-47).

Gaussian RBF networks estimate M, C and G element by element (Ge, Lee & Harris 1998):
``M_hat_kj = W_M,kj . xi_M(q)``, ``C_hat_kj = W_C,kj . xi_C([q; dq])``,
``G_hat_k = W_G,k . xi_G(q)``;
``tau = M_hat ddq_r + C_hat dq_r + G_hat + Kp r + Ki int r dt + K sgn(r)``; the weights adapt as
``dW_M,kj = Gamma_M,k xi_M ddq_r,j r_k``, ``dW_C,kj = Gamma_C,k xi_C dq_r,j r_k``,
``dW_G,k = Gamma_G,k xi_G r_k`` (read with the Lyapunov function of Eq. 48), each minus
``sigma W`` when a leakage ``sigma`` (1/s, sigma-modification) is given: without excitation the
weights then decay with time constant ``1/sigma``, so measurement noise cannot make them drift
without bound (docs/actuator.md).

The flat state is ``[z1, z2, W_M (C order), W_C, W_G]``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._materialize import materialize
from .antiwindup import AbstractAntiWindup, NoAntiWindup
from .base import (
    AbstractController,
    ControllerState,
    RBFWeights,
    flatten_scalars,
    sliding_scalars,
)
from .basis import GaussianBasis
from .sign import AbstractSign

__all__ = ["AdaptiveRBFController"]


class AdaptiveRBFController(AbstractController):
    """The paper's adaptive controller. Gains are 2-vectors; ``gamma_*`` (2,) per output row k.

    ``basis_M`` and ``basis_G`` take q (2 inputs), ``basis_C`` takes [q; dq] (4 inputs); their node
    counts are static sizes. ``leakage`` (scalar, 1/s) None: no leakage (the paper's);
    ``anti_windup``: what the integral of r does while the actuator limits the torque.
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
    leakage: Float[Array, ""] | None = None
    anti_windup: AbstractAntiWindup = NoAntiWindup()

    def init(self, dtype=None):
        dtype = dtype or jnp.result_type(self.Kp)
        nM, nC, nG = self.basis_M.nodes, self.basis_C.nodes, self.basis_G.nodes
        W = RBFWeights(
            W_M=jnp.zeros((2, 2, nM), dtype),
            W_C=jnp.zeros((2, 2, nC), dtype),
            W_G=jnp.zeros((2, nG), dtype),
        )
        return ControllerState(z=jnp.zeros(2, dtype), W=W)

    def _split(self, s):
        nM, nC, nG = self.basis_M.nodes, self.basis_C.nodes, self.basis_G.nodes
        i = 2
        WM, i = s[i : i + 4 * nM], i + 4 * nM
        WC, i = s[i : i + 4 * nC], i + 4 * nC
        WG = s[i : i + 2 * nG]
        return s[0:2], WM, WC, WG

    def _estimates_scalar(self, q, dq, s):
        _, WM, WC, WG = self._split(s)
        xM = self.basis_M.scalars(q)
        xC = self.basis_C.scalars((*q, *dq))
        xG = self.basis_G.scalars(q)
        nM, nC, nG = len(xM), len(xC), len(xG)

        def dot(W, off, x):
            acc = W[off] * x[0]
            for n in range(1, len(x)):
                acc = acc + W[off + n] * x[n]
            return acc

        Mh = [[dot(WM, (2 * k + j) * nM, xM) for j in range(2)] for k in range(2)]
        Ch = [[dot(WC, (2 * k + j) * nC, xC) for j in range(2)] for k in range(2)]
        Gh = [dot(WG, k * nG, xG) for k in range(2)]
        return Mh, Ch, Gh, (xM, xC, xG)

    def scalar_call(self, t, q, dq, ref, s):
        st = materialize(sliding_scalars(self.mu, q, dq, ref), t)
        Mh, Ch, Gh, feats = self._estimates_scalar(q, dq, s)
        xM, xC, xG = materialize(feats, t)  # shared by ~70 weight derivatives
        a, v, r = st.ddq_r, st.dq_r, st.r
        tau = tuple(
            Mh[k][0] * a[0]
            + Mh[k][1] * a[1]
            + Ch[k][0] * v[0]
            + Ch[k][1] * v[1]
            + Gh[k]
            + self.Kp[k] * r[k]
            + self.Ki[k] * s[k]
            + self.K[k] * self.sign(r[k])
            for k in range(2)
        )
        gr_M = [self.gamma_M[k] * r[k] for k in range(2)]
        gr_C = [self.gamma_C[k] * r[k] for k in range(2)]
        dWM = [gr_M[k] * a[j] * x for k in range(2) for j in range(2) for x in xM]  # Eq. 45
        dWC = [gr_C[k] * v[j] * x for k in range(2) for j in range(2) for x in xC]  # Eq. 46
        dWG = [self.gamma_G[k] * r[k] * x for k in range(2) for x in xG]  # Eq. 47
        if self.leakage is not None:  # sigma-modification, in the flat order of the weights
            _, WM, WC, WG = self._split(s)
            sig = self.leakage
            dWM = [d - sig * w for d, w in zip(dWM, WM)]
            dWC = [d - sig * w for d, w in zip(dWC, WC)]
            dWG = [d - sig * w for d, w in zip(dWG, WG)]
        return tau, (*r, *dWM, *dWC, *dWG)

    def integral_rate(self, ds, tau_cmd, tau_lim):
        return (*self.anti_windup(ds[:2], tau_cmd, tau_lim, self.Ki), *ds[2:])

    def estimates(self, q, dq, state):
        Mh, Ch, Gh, _ = self._estimates_scalar((q[0], q[1]), (dq[0], dq[1]), flatten_scalars(state))
        return jnp.asarray(Mh), jnp.asarray(Ch), jnp.stack(Gh)

    @property
    def integral_gain(self):
        return self.Ki

    @property
    def sliding_gain(self):
        return self.mu
