"""Sensors between plant and controller: noise reproducible, seed-dependent and neutral at zero,
quantisation with a straight-through gradient, the velocity from differences, and leakage of
the RBF weights under noise (issue: tuning on a real actuator)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SIM, make

from ara_jax.app.sweep import run_sweep
from ara_jax.config import resolve
from ara_jax.config.sweep import parse_sweep
from ara_jax.sim import Sensor

SAMPLED = {"controller.control_rate_hz": 1000.0}
NOISY = {
    **SAMPLED,
    "sensor.q_noise_std": [1e-4, 2e-4],
    "sensor.dq_noise_std": [1e-2, 1e-2],
}


def _metrics(flat):
    _, sc, settings = make(flat)
    return SIM(sc, settings, True)


@pytest.mark.check
def test_zero_noise_sensor_is_exactly_no_sensor():
    a = _metrics(SAMPLED)
    b = _metrics({**SAMPLED, "sensor.q_noise_std": [0.0, 0.0], "sensor.seed": 7})
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)


@pytest.mark.check
def test_noise_is_reproducible_and_seed_dependent():
    a = _metrics({**NOISY, "sensor.seed": 3})
    b = _metrics({**NOISY, "sensor.seed": 3})
    c = _metrics({**NOISY, "sensor.seed": 4})
    clean = _metrics(SAMPLED)
    np.testing.assert_array_equal(a.trajectory.tau, b.trajectory.tau)
    assert not np.allclose(a.trajectory.tau, c.trajectory.tau, rtol=1e-6)
    # the noise moves the torque by a few N m, not more (Kp 90 x noise on r)
    dev = np.abs(np.asarray(a.trajectory.tau) - np.asarray(clean.trajectory.tau))
    assert 0.0 < dev.max() < 20.0


@pytest.mark.extended
def test_noise_alone_equals_noise_in_a_sweep():
    """A sweep over sensor.seed: equal seeds give equal rows, each the single run's numbers."""
    flat = {**NOISY, "sim.t_final": 0.4, "sim.save_dt": 0.02, "sim.settle_time": 0.2}
    flat["sim.precision"] = "float64"
    from helpers import nested

    raw = nested(flat)
    raw["sweep"] = {"mode": "grid", "axes": {"sensor.seed": {"values": [3, 4, 3]}}}
    cfg = resolve({k: v for k, v in raw.items() if k != "sweep"})
    res = run_sweep(cfg, parse_sweep(raw, cfg), None, progress=False)
    e = res.metrics["rms_error"]
    np.testing.assert_array_equal(e[0], e[2])
    assert not np.allclose(e[0], e[1], rtol=1e-9)
    alone = _metrics({**NOISY, "sensor.seed": 3, "sim.precision": "float64"})
    np.testing.assert_allclose(e[0], alone.metrics.rms_error, rtol=1e-12)


def _sensor(**kw):
    f = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731
    args = dict(
        q_noise_std=f([0.0, 0.0]),
        q_resolution=f([0.0, 0.0]),
        dq_noise_std=f([0.0, 0.0]),
        dq_filter_hz=f([50.0, 50.0]),
        seed=f(0.0),
    )
    args.update({k: f(v) if k != "dq_estimate" else v for k, v in kw.items()})
    return Sensor(**args)


@pytest.mark.check
def test_quantisation_rounds_and_passes_the_gradient_through():
    s = _sensor(q_resolution=[0.01, 0.001])
    z = jnp.zeros((), jnp.float64)

    def q_meas(q):
        q_m, _, _, _ = s.measure(0, (q[0], q[1]), (z, z), (z, z), (z, z), 1e-3, True)
        return jnp.stack(q_m)

    q = jnp.array([0.12345, -0.56789])
    np.testing.assert_allclose(q_meas(q), [0.12, -0.568], atol=1e-12)
    np.testing.assert_allclose(jax.jacfwd(q_meas)(q), np.eye(2), atol=0)


@pytest.mark.check
def test_velocity_from_differences_converges_to_a_ramp():
    """q = v t sampled exactly: the filtered difference is v (1 - (1 - alpha)^k) after the first
    sample, alpha = 1 - exp(-2 pi f Tc)."""
    s = _sensor(dq_estimate="difference", dq_filter_hz=[20.0, 20.0])
    Tc, v = 1e-3, np.array([0.5, -1.0])
    z = jnp.zeros((), jnp.float64)
    prev, filt = (z, z), (z, z)
    alpha = 1.0 - np.exp(-2 * np.pi * 20.0 * Tc)
    for k in range(200):
        q = tuple(jnp.asarray(v[j] * k * Tc) for j in range(2))
        _, dq_m, prev, filt = s.measure(k, q, (z, z), prev, filt, Tc, k == 0)
    np.testing.assert_allclose(jnp.stack(dq_m), v * (1 - (1 - alpha) ** 199), rtol=1e-9)


def _weight_norm(leakage):
    flat = {
        **SAMPLED,
        "sensor.q_noise_std": [3e-4, 3e-4],
        "sensor.dq_estimate": "difference",
        "sensor.seed": 1,
        "sim.t_final": 24.0,
        "sim.save_dt": 0.5,
        "sim.settle_time": 2.0,
    }
    if leakage is not None:
        flat["controller.rbf.leakage"] = leakage
    _, sc, settings = make(flat, dtype=jnp.float32, short=False)
    out = SIM(sc, settings, True)
    w = np.asarray(out.trajectory.diagnostics[:, 7])
    t = np.asarray(out.trajectory.t)
    return w[np.searchsorted(t, 12.0)], w[-1], out.metrics


@pytest.mark.extended
def test_leakage_bounds_the_weights_under_noise():
    """With encoder noise and the velocity from differences, the paper's adaptation lets the RBF
    weights drift on (their norm still grows by > 10% from 12 s to 24 s); a leakage of 0.05/s
    holds them (< 3%), at a small cost in tracking."""
    w12, w24, m = _weight_norm(None)
    assert w24 > 1.1 * w12, (w12, w24)
    l12, l24, ml = _weight_norm(0.05)
    assert abs(l24 - l12) < 0.03 * l12, (l12, l24)
    assert l24 < w24
    assert not bool(m.diverged) and not bool(ml.diverged)
