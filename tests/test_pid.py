"""The PID kind (control/pid.py): its law, its closed loop on case 7.2, its anti-windup, and
every surface the configuration derives from its declaration (validate, notices, tuned.json,
tune.params) without an edit outside its module."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import nested

from ara_jax._errors import AraNotice, ConfigError
from ara_jax.app.run import run
from ara_jax.config.build import params_from_config
from ara_jax.config.gains import gains_from_config, validate_gains
from ara_jax.config.load import load_raw
from ara_jax.config.schema import resolve
from ara_jax.config.tune import parse_tune
from ara_jax.control import PIDController, PIDParams, Reference
from ara_jax.control.pid import PIDState

PID = {"controller.kind": "pid"}


@pytest.mark.check
def test_pid_law_on_arrays():
    """tau = Kp e + Ki z + Kd d; the state's rates are (e, w_d (de - d)), float64."""
    rng = np.random.default_rng(0)
    Kp, Ki, Kd, f = (rng.uniform(1, 100, 2) for _ in range(4))
    c = PIDController(Kp=jnp.asarray(Kp), Ki=jnp.asarray(Ki), Kd=jnp.asarray(Kd),
                      w_d=jnp.asarray(2 * np.pi * f))  # fmt: skip
    for _ in range(5):
        q, dq, qd, dqd, ddqd, z, d = (rng.normal(size=2) for _ in range(7))
        state = PIDState(z=jnp.asarray(z), d=jnp.asarray(d))
        tau, ds = c(0.0, jnp.asarray(q), jnp.asarray(dq), Reference(qd, dqd, ddqd), state)
        e, de = qd - q, dqd - dq
        np.testing.assert_allclose(tau, Kp * e + Ki * z + Kd * d, rtol=1e-13)
        np.testing.assert_allclose(ds.z, e, rtol=1e-13)
        np.testing.assert_allclose(ds.d, 2 * np.pi * f * (de - d), rtol=1e-12)


@pytest.mark.check
def test_pid_tree_and_declared_surfaces(tmp_path):
    """The tree holds the PID's own fields; export writes its gains and the filter corner, a
    round trip through --gains gives no notice; a key of another kind is a notice in a file
    and an error in --set; tune.params takes its keys and refuses the networks'."""
    cfg = resolve(nested(PID))
    tree = params_from_config(cfg).controller
    assert isinstance(tree, PIDParams)
    assert len(jax.tree_util.tree_leaves(tree)) == 5  # Kp Ki Kd derivative_filter_hz, aw gain
    doc = gains_from_config(cfg)
    assert set(doc["controller"]) == {"kind", "Kp", "Ki", "Kd", "derivative_filter_hz"}
    validate_gains(doc)
    with warnings.catch_warnings():
        warnings.simplefilter("error", AraNotice)
        raw = load_raw(None, ['controller.kind="pid"'], gains=doc)  # no notice: a round trip
    assert resolve(raw)["controller.derivative_filter_hz"].tolist() == [50.0, 50.0]
    p = tmp_path / "c.toml"
    p.write_text('[controller]\nkind = "pid"\n[controller.rbf]\nwidth = 3.0\n')
    with pytest.warns(AraNotice, match="controller.rbf: unused, only controller.kind = "):
        load_raw(p)
    with pytest.raises(ConfigError, match="controller.K: only controller.kind = 'robust'"):
        load_raw(None, ['controller.kind="pid"', "controller.K=5"])
    tune = {
        "params": ["controller.Kp", "controller.derivative_filter_hz"],
        "train": {"axes": {"plant.payload_mass": {"values": [0.0, 1.0]}}},
        "validate": {"axes": {"plant.payload_mass": {"values": [0.5]}}},
    }
    spec = parse_tune({"tune": tune}, cfg)
    assert spec.params == ("controller.Kp", "controller.derivative_filter_hz")
    tune["params"] = ["controller.rbf.width"]
    with pytest.raises(ConfigError, match="controller.rbf.width needs controller.kind = "):
        parse_tune({"tune": tune}, cfg)


@pytest.mark.check
def test_pid_filter_corner_is_checked_at_the_sample_rate():
    with pytest.raises(ConfigError, match=r"controller.derivative_filter_hz: expected below"):
        resolve(nested({**PID, "controller.control_rate_hz": 1000.0,
                        "controller.derivative_filter_hz": 400.0}))  # fmt: skip
    resolve(nested({**PID, "controller.control_rate_hz": 1000.0,
                    "controller.derivative_filter_hz": 300.0}))  # fmt: skip


def test_pid_closed_loop_and_anti_windup():
    """On case 7.2 (2 s, float64, a start 0.4/0.3 rad off the reference, a feasible torque
    limit) the PID follows to a few hundredths of a rad after 1 s; each anti-windup strategy
    keeps the command at the limit for less of the run and settles closer than the plain
    integral, on both joints."""
    base = {**PID, "sim.t_final": 2.0, "sim.settle_time": 1.0, "sim.precision": "float64",
            "initial.q": [0.4, -0.3], "actuator.tau_max": [130.0, 80.0]}  # fmt: skip
    m = {
        aw: run(resolve(nested({**base, "controller.anti_windup": aw})), False).metrics
        for aw in ("none", "conditional", "back_calculation")
    }
    assert not any(x["diverged"] for x in m.values())
    assert np.all(np.asarray(m["none"]["rms_error_settled"]) < 0.05), m["none"]
    for aw in ("conditional", "back_calculation"):
        for metric in ("saturation_fraction", "rms_error_settled"):
            assert np.all(np.asarray(m[aw][metric]) < np.asarray(m["none"][metric])), (aw, m)
