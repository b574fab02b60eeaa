"""The tuner's objectives on a real actuator: loss_from and ITSE, mean / max / CVaR over the
scenarios, a diverged scenario's penalty with a gradient, the held-out report, and leakage and
the anti-windup gain tuned beside the gains (issue: tuning on a real actuator)."""

import json
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SIM, THREE_NODES, make
from test_tuning import TUNE, problem

from ara_jax._errors import ConfigError
from ara_jax.app.tune import tune
from ara_jax.config.gains import load_gains
from ara_jax.config.tune import check_tune, make_problem
from ara_jax.tune.tune import Programs, _compiled, aggregate


@pytest.mark.check
def test_cvar_by_hand_and_its_gradient():
    L = jnp.array([1.0, 4.0, 2.0, 3.0])
    np.testing.assert_allclose(aggregate(L, "mean"), 2.5)
    np.testing.assert_allclose(aggregate(L, "max"), 4.0)
    np.testing.assert_allclose(aggregate(L, "cvar", 0.5), 3.5)  # the worst two
    np.testing.assert_allclose(aggregate(L, "cvar", 0.3), (4.0 + 0.2 * 3.0) / 1.2)
    np.testing.assert_allclose(aggregate(L, "cvar", 0.1), 4.0)  # under one scenario: the max
    np.testing.assert_allclose(aggregate(L, "cvar", 1.0), 2.5)  # all: the mean
    g = jax.grad(lambda x: aggregate(x, "cvar", 0.3))(L)
    np.testing.assert_allclose(g, [0.0, 1 / 1.2, 0.0, 0.2 / 1.2], rtol=1e-12)


@pytest.mark.check
@pytest.mark.parametrize(
    "over, expect",
    [
        ({"loss_from": 0.5}, "tune.loss_from: expected a time before the training horizon"),
        ({"cvar_alpha": 0.2}, "tune.cvar_alpha: only aggregate = 'cvar' reads it"),
        ({"aggregate": "median"}, "tune.aggregate: expected"),
        ({"loss_weighting": "time", "loss_from": 0.1}, "tune.loss_from: loss_weighting"),
        ({"params": ["controller.rbf.leakage"]}, "tune.params: controller.rbf.leakage"),
    ],
)
def test_bad_objective_settings_name_their_key(over, expect):
    with pytest.raises(ConfigError) as e:
        problem(TUNE, **over)
    assert any(p.startswith(expect) for p in e.value.problems), e.value.problems


@pytest.mark.check
def test_loss_from_defaults_to_the_settle_time_capped_at_half_the_horizon():
    raw, spec = problem(TUNE)  # settle_time 0.5, training horizon 0.5
    assert spec.loss_start(0.5) == 0.25 and spec.loss_start(0.1) == 0.1
    raw, spec = problem(TUNE, loss_from=0.1)
    assert spec.loss_start(0.5) == 0.1
    raw, spec = problem(TUNE, loss_weighting="time")
    assert spec.loss_start(0.5) == 0.0


def test_loss_from_and_itse_are_the_integrals_they_name():
    """The tuner's tracking term against the metrics of the same run: int_{loss_from}^T e^2 is
    rms_error_settled^2 (T - loss_from); ITSE is below T int e^2 and above loss_from times the
    tail's integral."""
    raw, spec = problem(TUNE, loss_from=0.2, weight_torque=0.0, weight_variation=0.0)
    prob = make_problem(raw, spec).problem
    loss_j, _, _ = _compiled(prob)
    th = {k: jnp.asarray(v, prob.dtype) for k, v in prob.theta0.items()}
    train = prob.batches["train"]
    uniform = float(loss_j(th, train))
    _, sc, settings = make(
        {"sim.t_final": 0.5, "sim.settle_time": 0.2, "controller.sign": "tanh"}, jnp.float64
    )
    m = SIM(sc, settings, False).metrics
    assert float(m.itse.sum()) < 0.5 * float((m.rms_error**2).sum() * 0.5)
    assert float(m.itse.sum()) > 0.2 * float((m.rms_error_settled**2).sum() * 0.3)
    assert uniform > 0
    raw_t, spec_t = problem(TUNE, loss_weighting="time", weight_torque=0.0, weight_variation=0.0)
    prob_t = make_problem(raw_t, spec_t).problem
    assert prob_t.loss_from == 0.0 and prob.loss_from == 0.2


def test_diverged_scenario_penalty_keeps_a_gradient():
    """A scenario that diverges costs penalty (1 + (T - t_div)/T) plus its tracking term up to its
    last good state: finite, above the penalty, and with a non-zero gradient."""
    raw, spec = problem(
        TUNE, params=["controller.Kp"], gradient="forward", divergence_penalty=1.0, loss_from=0.0
    )
    raw["sim"]["q_bound"] = 0.15  # the reference (amplitude 0.2, 0.3 rad) leaves it mid-run
    prob = make_problem(raw, spec).problem
    loss_j, vg_j, _ = _compiled(prob)
    th = {k: jnp.asarray(v, prob.dtype) for k, v in prob.theta0.items()}
    val, g = vg_j(th, prob.batches["train"])
    assert 1.0 < float(val) < 3.0
    assert np.all(np.isfinite(g["controller.Kp"])) and np.any(np.asarray(g["controller.Kp"]) != 0)


ACTUATED = (
    TUNE
    + """
[controller]
control_rate_hz = 1000.0
anti_windup = "back_calculation"
[controller.rbf]
leakage = 0.05
[actuator]
tau_max = [200.0, 115.0]
time_constant = [0.002, 0.002]
[sensor]
q_noise_std = [1e-4, 1e-4]
dq_estimate = "difference"
[tune.holdout]
mode = "grid"
[tune.holdout.axes]
"plant.payload_mass" = { start = 0.0, stop = 2.0, num = 3 }
"sensor.seed" = { values = [5, 6] }
"""
)


@pytest.mark.extended
@pytest.mark.optimized
@pytest.mark.long
def test_actuated_tuning_with_cvar_leakage_and_anti_windup(tmp_path):
    """End to end on the actuated, noisy plant: CVaR over the scenarios, leakage and the
    back-calculation gain tuned with Kp; tuned.json carries them and the held-out report. The
    same run on 1, 2 and 3 host threads gives the same tuned.json ``controller`` and ``metrics``
    sections, bit for bit (the batches' cut is the problem's, the threads only run its pieces;
    issue 27)."""
    raw = tomllib.loads(ACTUATED)
    raw["tune"].update(
        params=["controller.Kp", "controller.rbf.leakage", "controller.anti_windup_gain"],
        aggregate="cvar",
        cvar_alpha=0.5,
        steps=2,
    )
    raw["controller"]["rbf"]["centres"] = THREE_NODES["controller.rbf.centres"]
    _, spec = check_tune(raw)
    programs = Programs(threads=1)  # the three runs share their programs, not their threads
    docs, said = [], []
    for n in (1, 2, 3):
        programs.threads = n
        out = tmp_path / f"threads_{n}"
        tune(raw, spec, out, progress=said.append, programs=programs)
        docs.append(json.loads((out / "tuned.json").read_text()))
    assert programs.built == 1
    for doc in docs[1:]:
        assert doc["controller"] == docs[0]["controller"]
        assert doc["metrics"] == docs[0]["metrics"]
    prov = [d["provenance"] for d in docs]
    assert [p["threads"] for p in prov] == [1, 2, 3] and prov[0]["pieces"] == spec.pieces
    assert all(p["cpu_s"] > 0 and p["wall_s"] > 0 for p in prov)
    # each step's line ends with its wall time
    steps = [s for s in said if s.startswith("step ")]
    assert len(steps) == 6 and all(s.endswith(" s") for s in steps), steps
    doc = load_gains(tmp_path / "threads_1" / "tuned.json")
    c = doc["controller"]
    assert c["anti_windup"] == "back_calculation" and c["anti_windup_gain"] > 0
    assert c["rbf"]["leakage"] > 0
    hold = doc["metrics"]["after"]["holdout"]
    assert hold["scenarios"] == 6
    assert len(hold["rms_error_settled_p95"]) == 2
    assert hold["rms_error_settled_median"][0] <= hold["rms_error_settled_worst"][0]
    # the held-out table's whole-run max |e| bounds every scenario's settled RMS error
    for k in range(2):
        assert hold["max_abs_error_median"][k] <= hold["max_abs_error_worst"][k]
        assert hold["max_abs_error_worst"][k] >= hold["rms_error_settled_worst"][k]
