"""The actuator between the controller and the plant, and the sensors between the plant and the
controller (docs/actuator.md).

Actuator, per joint: the commanded torque is rate limited at the controller's sample instants
(``rate_max``, N m/s: a drive's slew limit on its command), clipped to ``[-tau_max, tau_max]``
(N m) and, when a ``time_constant`` (s) is given, passed through a first-order lag (the motor's
current loop: two more states, integrated with the arm). The plant receives the lag's output (or
the limited command, without a lag); the torque metrics are of that applied torque.

Sensors, at the controller's sample instants ``k``: the measured angle is
``q + q_noise_std n_k`` rounded to ``q_resolution`` (an encoder), the velocity either measured
(``dq + dq_noise_std n'_k``) or estimated from the measured angles by a backward difference,
first-order filtered at ``dq_filter_hz``. The noise ``n_k`` is standard normal, drawn from
``fold_in(key(seed), k)``: a function of the seed and the sample index only, so a scenario gets
the same noise alone or in a sweep, on any split. Rounding has no useful derivative: the gradient
goes straight through it (the derivative of ``q`` is used for that of ``round(q)``).

Every numeric field is a leaf (sweepable); a field left None is absent from the program (no
limit, no lag, no noise of that kind), so whether it is present is structural.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._declare import NONNEG, POS, choice, param

__all__ = ["Actuator", "Sensor", "DQ_ESTIMATES", "MIN_LAG_STEPS"]

DQ_ESTIMATES = ("measured", "difference")
#: The shortest first-order lag (a joint's motor, a rotor's), in steps of ``sim.dt``, that the
#: fixed-step solvers integrate accurately: the configuration refuses a shorter time constant.
MIN_LAG_STEPS = 5


class Actuator(eqx.Module):
    """Torque limits and motor lag per joint; each field (2,) or None (absent).

    ``tau_max`` N m (> 0), ``rate_max`` N m/s (> 0; needs sampled control), ``time_constant`` s
    (> 0; adds two states).
    """

    tau_max: Float[Array, 2] | None = param(
        optional=True,
        unit="N m",
        default_text="none (no limit)",
        doc="the torque limit, +-tau_max",
        **POS,
    )
    rate_max: Float[Array, 2] | None = param(
        optional=True,
        unit="N m/s",
        default_text="none (no limit)",
        doc="slew limit of the command, at each control sample",
        **POS,
    )
    time_constant: Float[Array, 2] | None = param(
        optional=True,
        unit="s",
        default_text="none (no lag)",
        doc="first-order motor lag (two states); at least 5 sim.dt",
        **POS,
    )

    @property
    def n_states(self) -> int:
        return 0 if self.time_constant is None else 2

    def limit(self, cmd, prev, Tc):
        """The limited command (2-tuple) from the commanded torque ``cmd`` and the limited command
        of the previous sample ``prev`` (2-tuples, N m); ``Tc`` the sample period (s; unused
        without a rate limit)."""
        out = []
        for k in range(2):
            u = cmd[k]
            if self.rate_max is not None:
                step = self.rate_max[k] * Tc
                u = prev[k] + jnp.clip(u - prev[k], -step, step)
            if self.tau_max is not None:
                u = jnp.clip(u, -self.tau_max[k], self.tau_max[k])
            out.append(u)
        return tuple(out)

    def at_limit(self, u):
        """1 where the limited command ``u`` (2-tuple) sits at ``+-tau_max``, else 0 (2-tuple)."""
        one = u[0] * 0.0 + 1.0
        return tuple(jnp.where(jnp.abs(u[k]) >= self.tau_max[k], one, one * 0.0) for k in range(2))

    def lag_rate(self, u, tau_a):
        """``d tau_a / dt = (u - tau_a) / time_constant`` (2-tuples, N m/s)."""
        return tuple((u[k] - tau_a[k]) / self.time_constant[k] for k in range(2))


class Sensor(eqx.Module):
    """Encoder noise and resolution, and the velocity the controller sees.

    ``q_noise_std`` (2,) rad, ``q_resolution`` (2,) rad (0: none), ``dq_noise_std`` (2,) rad/s
    (measured velocity), ``dq_filter_hz`` (2,) Hz (velocity from differences), ``seed`` (scalar,
    a whole number); ``dq_estimate`` ("measured" or "difference") is static.
    """

    q_noise_std: Float[Array, 2] = param(
        unit="rad", default=[0.0, 0.0], doc="encoder noise, at each control sample", **NONNEG
    )
    q_resolution: Float[Array, 2] = param(
        unit="rad", default=[0.0, 0.0], doc="encoder quantisation step (0: none)", **NONNEG
    )
    dq_noise_std: Float[Array, 2] = param(
        unit="rad/s", default=[0.0, 0.0], doc="noise of a measured velocity", **NONNEG
    )
    dq_filter_hz: Float[Array, 2] = param(
        unit="Hz", default=[50.0, 50.0], doc="difference: the first-order filter's corner", **POS
    )
    seed: Float[Array, ""] = param("int", default=0, doc="the noise's seed (sweepable)", lo=0)
    dq_estimate: str = choice(
        DQ_ESTIMATES, "measured",
        doc="measured (dq plus noise) or difference (of the measured q, filtered)",
    )  # fmt: skip

    def noise(self, k, dtype):
        """Four standard normal numbers (q1, q2, dq1, dq2) for sample ``k`` (an integer)."""
        key = jax.random.fold_in(jax.random.PRNGKey(self.seed.astype(jnp.uint32)), k)
        n = jax.random.normal(key, (4,), dtype)
        return tuple(n[i] for i in range(4))

    def measure(self, k, q, dq, prev_q, dq_filt, Tc, first):
        """What the controller sees at sample ``k``: ``(q_m, dq_m, prev_q', dq_filt')``.

        ``q, dq`` the true state (2-tuples); ``prev_q`` the previous sample's measured angle and
        ``dq_filt`` the filtered difference (the estimator's state, 2-tuples); ``Tc`` the sample
        period (s); ``first`` true at the first sample (the difference is then zero)."""
        dtype = jnp.result_type(q[0])
        n = self.noise(k, dtype)
        q_m = []
        for j in range(2):
            x = q[j] + self.q_noise_std[j] * n[j]
            res = self.q_resolution[j]
            safe = jnp.where(res > 0, res, 1.0)
            rounded = jnp.round(x / safe) * safe
            # straight-through: the value is the rounded angle, the derivative that of x
            x = jnp.where(res > 0, x + jax.lax.stop_gradient(rounded - x), x)
            q_m.append(x)
        q_m = tuple(q_m)
        if self.dq_estimate == "measured":
            dq_m = tuple(dq[j] + self.dq_noise_std[j] * n[2 + j] for j in range(2))
            return q_m, dq_m, prev_q, dq_filt
        diff = tuple(jnp.where(first, 0.0 * q_m[j], (q_m[j] - prev_q[j]) / Tc) for j in range(2))
        alpha = tuple(1.0 - jnp.exp(-2.0 * math.pi * self.dq_filter_hz[j] * Tc) for j in range(2))
        filt = tuple(dq_filt[j] + alpha[j] * (diff[j] - dq_filt[j]) for j in range(2))
        return q_m, filt, q_m, filt
