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

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._declare import NONNEG, POS, Derived, Spec, choice, param, subtable
from .._materialize import materialize
from .antiwindup import AbstractAntiWindup, NoAntiWindup
from .base import (
    AbstractController,
    ControllerState,
    RBFWeights,
    flatten_scalars,
    sliding_scalars,
)
from .basis import BASIS_KINDS, RBF_INPUTS, RBF_NETS, AbstractBasis
from .kinds import (
    AbstractControllerParams,
    anti_windup_field,
    anti_windup_gain_field,
    controller_anti_windup,
    controller_sign,
    register,
    sign_field,
    sign_width_field,
)
from .mlp import MLPParams
from .robust import sliding_gains
from .sign import AbstractSign

__all__ = [
    "AdaptiveRBFController",
    "AdaptiveRBFParams",
    "RBFParams",
    "RBF_INPUTS",
    "RBF_NETS",
    "RBF_ALIASES",
    "PAPER_CENTRES",
]

#: The paper's centres (section 7.2), on every input of every network.
PAPER_CENTRES = [-1.3, -1.2, -0.6, 0.0, 0.6, 1.1, 1.6]


class AdaptiveRBFController(AbstractController):
    """The paper's adaptive controller. Gains are 2-vectors; ``gamma_*`` (2,) per output row k.

    ``basis_M`` and ``basis_G`` take q (2 inputs), ``basis_C`` takes [q; dq] (4 inputs); their node
    counts are static sizes; any basis with ``nodes`` and ``scalars`` serves (the Gaussian RBF,
    or a learned MLP: ``mlp.py``). ``leakage`` (scalar, 1/s) None: no leakage (the paper's);
    ``anti_windup``: what the integral of r does while the actuator limits the torque.
    """

    Kp: Float[Array, 2]
    Ki: Float[Array, 2]
    K: Float[Array, 2]
    mu: Float[Array, 2]
    gamma_M: Float[Array, 2]
    gamma_C: Float[Array, 2]
    gamma_G: Float[Array, 2]
    basis_M: AbstractBasis
    basis_C: AbstractBasis
    basis_G: AbstractBasis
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


def _centres(net: str):
    return param(
        "centres",
        unit="rad" if net != "C" else "rad, rad/s",
        default=Derived("controller.rbf.centres on every input", None),
        doc=f"the {net} network's centres (inputs x nodes)",
        tunable="centres",
        tune_doc=f"centres per input and node of the {net} network",
    )


def _width(net: str):
    return param(
        "scalar_or_vec",
        default=Derived("controller.rbf.width", None),
        doc=f"the {net} network's widths, one per node (or one for all)",
        tunable="log",
        tune_doc=f"log-width per node of the {net} network",
        **POS,
    )


_GAMMA = {"M": 6.0, "C": 13.0, "G": 7.0}


def _gamma(net: str):
    return param(
        "scalar_or_vec",
        default=_GAMMA[net],
        doc=f"adaptation gain of the {net} network, per joint (or one for both)",
        tunable="log_mean",
        tune_doc=f"log adaptation gain of the {net} network",
        **NONNEG,
    )


class RBFParams(eqx.Module):
    """``[controller.rbf]``: ``basis`` (the Gaussians, or ``"mlp"``: a learned basis, the
    ``[controller.mlp]`` table, which has no centres or widths); per network X in M, C, G the
    ``centres_X`` (inputs, nodes) rad or
    rad/s, ``width_X`` (nodes,) (or a scalar for all), ``gamma_X`` (2,) adaptation gains; ``nodes``
    the active node count (a leaf: node counts share a program) or None for all of them;
    ``leakage`` the sigma-modification gain or None (none, structurally). ``ALIASES``: the keys
    that set every network at once (the configuration expands them)."""

    basis: str = choice(
        BASIS_KINDS, BASIS_KINDS.default,
        doc="the networks' basis (control/basis.py: BASIS_KINDS): the paper's Gaussians, a "
        "learned MLP ([controller.mlp]), or a kind registered there",
    )  # fmt: skip
    centres_M: Float[Array, "2 n"] = _centres("M")
    width_M: Float[Array, " n"] = _width("M")
    gamma_M: Float[Array, 2] = _gamma("M")
    centres_C: Float[Array, "4 n"] = _centres("C")
    width_C: Float[Array, " n"] = _width("C")
    gamma_C: Float[Array, 2] = _gamma("C")
    centres_G: Float[Array, "2 n"] = _centres("G")
    width_G: Float[Array, " n"] = _width("G")
    gamma_G: Float[Array, 2] = _gamma("G")
    nodes: Float[Array, ""] | None = param(
        "int", optional=True, lo=1, default_text="every centre given",
        doc="the active node count (a mask over the centres given)",
    )  # fmt: skip
    leakage: Float[Array, ""] | None = param(
        "float", optional=True, unit="1/s", default_text="none (the paper's)",
        doc="sigma-modification: dW = (the paper's) - leakage W",
        tunable="log", tune_doc="log leakage (sigma-modification)", **NONNEG,
    )  # fmt: skip


#: ``[controller.rbf]`` keys that set every network (``centres`` and ``width``), with their
#: declarations; ``centre_scale`` is a tuned parameter only (one log-scale of every centre).
RBF_ALIASES = {
    "centres": Spec(kind="centres", default=PAPER_CENTRES, doc="every network's centres"),
    "width": Spec(
        kind="scalar_or_vec",
        default=14.0,
        doc="every network's widths",
        tunable="shared_log",
        tune_doc="one log-width shared by every node of every network",
        **POS,
    ),
    "centre_scale": Spec(
        kind="float",
        tunable="log_scale",
        tune_doc="one log-scale multiplying every centre",
        tune_only=True,
    ),
}


@register
class AdaptiveRBFParams(AbstractControllerParams):
    """``controller.kind = "adaptive_rbf"`` (the paper's, the default): the sliding-mode gains,
    the sign, the anti-windup of the integral of r and the three networks (``rbf``)."""

    kind = "adaptive_rbf"
    estimates = "adapted"
    Kp: Float[Array, 2] = sliding_gains()["Kp"]
    Ki: Float[Array, 2] = sliding_gains()["Ki"]
    K: Float[Array, 2] = sliding_gains()["K"]
    mu: Float[Array, 2] = sliding_gains()["mu"]
    sign: str = sign_field()
    sign_width: Float[Array, ""] = sign_width_field()
    anti_windup: str = anti_windup_field()
    anti_windup_gain: Float[Array, ""] | None = anti_windup_gain_field()
    rbf: RBFParams | None = subtable(RBFParams, "the three networks (Eqs. 45-47)")
    mlp: MLPParams | None = subtable(MLPParams, "the learned basis (controller.rbf.basis = 'mlp')")

    def build(self, plant, dtype):
        a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        two = lambda x: jnp.broadcast_to(a(x), (2,))  # noqa: E731
        r = self.rbf
        return AdaptiveRBFController(
            Kp=a(self.Kp),
            Ki=a(self.Ki),
            K=a(self.K),
            mu=a(self.mu),
            gamma_M=two(r.gamma_M),
            gamma_C=two(r.gamma_C),
            gamma_G=two(r.gamma_G),
            **self._bases(dtype),
            sign=controller_sign(self, dtype),
            leakage=None if r.leakage is None else a(r.leakage),
            anti_windup=controller_anti_windup(self, dtype),
        )

    def _bases(self, dtype) -> dict:
        nets = BASIS_KINDS[self.rbf.basis].networks(self.rbf, self.mlp, dtype)
        return {f"basis_{net}": nets[net] for net in RBF_NETS}
