"""The actuator between controller and plant: saturation, rate limit and lag against hand-computed
cases, the feasibility check, anti-windup (issue: tuning on a real actuator)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SIM, make, nested

from ara_jax._errors import ConfigError
from ara_jax.app.run import feasibility
from ara_jax.config import resolve
from ara_jax.control import ControllerState, ExactSign
from ara_jax.control.base import AbstractController
from ara_jax.sim import Actuator

pytestmark = pytest.mark.check


class ConstantTorque(AbstractController):
    """A controller that commands a constant torque: the actuator's input is then known."""

    tau: jax.Array
    sign: ExactSign

    def init(self, dtype=None):
        return ControllerState(z=jnp.zeros(2, dtype or jnp.float64), W=None)

    def scalar_call(self, t, q, dq, ref, s):
        return (self.tau[0] + 0.0 * t, self.tau[1] + 0.0 * t), (0.0 * s[0], 0.0 * s[1])

    def estimates(self, q, dq, state):
        return jnp.zeros((2, 2)), jnp.zeros((2, 2)), jnp.zeros(2)


def _constant(tau, actuator=None, flat=None):
    base = {"sim.t_final": 0.2, "sim.save_dt": 0.01, "sim.settle_time": 0.1}
    cfg, sc, settings = make({**base, **(flat or {})})
    ctrl = ConstantTorque(tau=jnp.asarray(tau, jnp.float64), sign=ExactSign(jnp.asarray(0.01)))
    return eqx.tree_at(
        lambda s: (s.controller, s.actuator), sc, (ctrl, actuator), is_leaf=lambda x: x is None
    ), settings


def test_saturation_is_the_clipped_command():
    """A command of [200, -100] under tau_max [120, 80] moves the arm exactly as a command of
    [120, -80] with no actuator; the applied torque and the time at the limit say so."""
    limited, settings = _constant([200.0, -100.0], Actuator(tau_max=jnp.array([120.0, 80.0])))
    ideal, _ = _constant([120.0, -80.0])
    a, b = SIM(limited, settings, True), SIM(ideal, settings, True)
    np.testing.assert_array_equal(a.trajectory.q, b.trajectory.q)
    np.testing.assert_array_equal(
        a.trajectory.tau, np.broadcast_to([120.0, -80.0], a.trajectory.tau.shape)
    )
    np.testing.assert_allclose(a.metrics.saturation_fraction, [1.0, 1.0], rtol=1e-12)
    np.testing.assert_allclose(a.metrics.max_abs_torque, [120.0, 80.0], rtol=1e-12)
    np.testing.assert_array_equal(b.metrics.saturation_fraction, [0.0, 0.0])


def test_rate_limit_ramps_by_rate_times_period():
    """From rest, a step command of [100, 50] under rate_max 1000 N m/s at 1 kHz: the limited
    command at sample k is min((k + 1) * 1 N m, command), held over the sample."""
    sc, settings = _constant(
        [100.0, 50.0],
        Actuator(rate_max=jnp.array([1000.0, 1000.0])),
        {"controller.control_rate_hz": 1000.0},
    )
    out = SIM(sc, settings, True)
    t = np.asarray(out.trajectory.t)
    k = np.round(t / 1e-3)
    hand = np.minimum((k + 1)[:, None] * 1.0, [100.0, 50.0])
    np.testing.assert_allclose(out.trajectory.tau, hand, rtol=1e-12, atol=1e-9)


def test_lag_is_first_order():
    """A constant command u through the motor lag: tau(t) = u (1 - exp(-t / T)), to the
    solver's accuracy (Heun, dt = T/50: relative error ~ (dt/T)^2)."""
    T = np.array([0.01, 0.02])
    sc, settings = _constant([100.0, 50.0], Actuator(time_constant=jnp.asarray(T)))
    out = SIM(sc, settings, True)
    t = np.asarray(out.trajectory.t)[:, None]
    hand = np.array([100.0, 50.0]) * (1.0 - np.exp(-t / T))
    np.testing.assert_allclose(out.trajectory.tau, hand, rtol=2e-4, atol=1e-6)
    # The plant receives the lagged torque: slower than the ideal actuator, never ahead of it.
    ideal, _ = _constant([100.0, 50.0])
    q_ideal = np.asarray(SIM(ideal, settings, True).trajectory.q)
    assert np.all(np.asarray(out.trajectory.q)[1:, 0] < q_ideal[1:, 0])


def _feasible(tau_max, payload=0.0):
    cfg = resolve(nested({"actuator.tau_max": tau_max, "plant.payload_mass": payload}))
    return feasibility(cfg)


def test_feasibility_check_flags_infeasible_limits():
    """Case 7.2 needs [123.8, 73.7] N m to follow its reference (inverse dynamics plus 25 N m of
    Coulomb friction): [95, 60] and [120, 80] are flagged, [130, 85] passes; a payload raises
    the demand."""
    peak, msg = _feasible([130.0, 85.0])
    assert msg is None
    np.testing.assert_allclose(peak, [123.76, 73.69], atol=0.05)
    for limit, joints in (([95.0, 60.0], "joint 1 and joint 2"), ([120.0, 80.0], "joint 1:")):
        _, msg = _feasible(limit)
        assert msg is not None and msg.startswith("actuator.tau_max:") and joints in msg
    heavier, _ = _feasible([130.0, 85.0], payload=1.0)
    assert heavier[0] > peak[0] + 20 and heavier[1] > peak[1] + 10


def test_required_torque_by_hand_at_rest_reference():
    """A constant reference (amplitude 0) needs only gravity: G(q_d), no friction (sgn 0 = 0)."""
    cfg, sc, _ = make({"reference.amplitude": [0.0, 0.0], "reference.offset": [0.3, -0.2]})
    from ara_jax.model.dynamics import mcg
    from ara_jax.sim import required_torque

    _, _, G = mcg(sc.plant, jnp.array([0.3, -0.2]), jnp.zeros(2))
    np.testing.assert_allclose(required_torque(sc, 0.7), G, rtol=1e-12)


@pytest.mark.parametrize(
    "flat, key",
    [
        ({"actuator.tau_max": [-1.0, 80.0]}, "actuator.tau_max"),
        ({"actuator.time_constant": [1e-4, 1e-2]}, "actuator.time_constant"),
        ({"actuator.rate_max": [1e3, 1e3]}, "controller.control_rate_hz"),
        ({"sensor.q_noise_std": [1e-4, 1e-4]}, "controller.control_rate_hz"),
        ({"actuator.tau_max": [100.0, 80.0], "sim.solver": "tsit5"}, "sim.solver"),
        ({"controller.anti_windup": "clamp"}, "controller.anti_windup"),
    ],
)
def test_bad_actuator_and_sensor_settings_name_their_key(flat, key):
    with pytest.raises(ConfigError) as e:
        resolve(nested(flat))
    assert any(p.startswith(key + ":") for p in e.value.problems), e.value.problems


def _step_response(anti_windup, kind="robust"):
    """A large step of the reference from rest under tight limits: q0 = 0, q_d = [1.2, 0.8]."""
    flat = {
        "controller.kind": kind,
        "controller.anti_windup": anti_windup,
        "reference.amplitude": [0.0, 0.0],
        "reference.offset": [1.2, 0.8],
        "initial.q": [0.0, 0.0],
        "actuator.tau_max": [130.0, 70.0],
        "sim.t_final": 4.0,
        "sim.save_dt": 0.005,
        "sim.settle_time": 3.0,
    }
    cfg, sc, settings = make(flat)
    out = SIM(sc, settings, True)
    e = np.asarray(out.trajectory.qd - out.trajectory.q)
    t = np.asarray(out.trajectory.t)
    overshoot = np.max(-e, axis=0)  # past the target (e < 0), rad
    outside = np.abs(e) > 0.02
    settle = np.array([t[np.nonzero(outside[:, k])[0].max()] for k in range(2)])
    return overshoot, settle, out.metrics


def test_anti_windup_cuts_overshoot_of_a_saturated_step():
    """Without anti-windup the integral of r winds up while the torque is clipped and the step
    overshoots; conditional integration and back-calculation cut the overshoot and settle
    sooner."""
    ov0, st0, m0 = _step_response("none")
    assert np.all(np.asarray(m0.saturation_fraction) > 0.02)  # the limit is active
    for kind in ("conditional", "back_calculation"):
        ov, st, _ = _step_response(kind)
        assert ov[0] < 0.7 * ov0[0], (kind, ov, ov0)
        assert st[0] < st0[0], (kind, st, st0)


def test_actuator_keys_are_sweepable_a_robustness_map():
    """tau_max is a numeric sweep axis (one program for every value): the time at the limit falls
    as the limit rises, and the values equal single runs."""
    from ara_jax.app.sweep import run_sweep
    from ara_jax.config.sweep import parse_sweep

    flat = {
        "actuator.tau_max": [120.0, 80.0],
        "sim.t_final": 0.4,
        "sim.save_dt": 0.02,
        "sim.settle_time": 0.2,
        "sim.precision": "float64",
    }
    raw = nested(flat)
    raw["sweep"] = {"mode": "grid", "axes": {"actuator.tau_max[0]": {"values": [90.0, 200.0]}}}
    cfg = resolve({k: v for k, v in raw.items() if k != "sweep"})
    res = run_sweep(cfg, parse_sweep(raw, cfg), None, progress=False)
    sat = res.metrics["saturation_fraction"][:, 0]
    assert sat[0] > sat[1] >= 0.0
    _, sc, settings = make({**flat, "actuator.tau_max": [90.0, 80.0]})
    alone = SIM(sc, settings, False).metrics
    np.testing.assert_allclose(res.metrics["rms_error"][0], alone.rms_error, rtol=1e-12)


def test_simulate_warns_before_an_infeasible_run_and_reports_the_peak(tmp_path, capsys):
    import json

    from ara_jax.app.main import main

    out = tmp_path / "s"
    args = ["simulate", "--out", str(out), "--set", "actuator.tau_max=[95, 60]"]
    for s in ("sim.t_final=2.0", "sim.settle_time=1.0", "sim.save_dt=0.05"):  # a period
        args += ["--set", s]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "notice: actuator.tau_max: following the reference needs up to [123.8, 73.7]" in err
    m = json.loads((out / "metrics.json").read_text())
    np.testing.assert_allclose(m["reference_peak_torque"], [123.76, 73.69], atol=0.05)
    assert m["saturation_fraction"][0] > 0 and m["units"]["saturation_fraction"] == "1"
