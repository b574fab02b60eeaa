"""Tuned gains that know where they hold: the feasible envelope, tuned.json's envelope block, the
warning outside it, and the no-regret objective (docs/tuning.md#envelope)."""

import copy
import json
import tomllib

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_central_differences
from test_tuning import TUNE, problem

from ara_jax._errors import ConfigError
from ara_jax.app.main import main
from ara_jax.batch.envelope import compare, feasible_grid
from ara_jax.config.envelope import envelope_check
from ara_jax.config.gains import (
    apply_gains,
    gains_from_config,
    load_gains,
    validate_gains,
    write_gains,
)
from ara_jax.config.schema import resolve, sim_settings
from ara_jax.config.sweep import parse_sweep, sweep_axes, sweep_base
from ara_jax.config.tune import baseline_losses, make_problem, parse_envelope
from ara_jax.sim.params import apply_axes, build
from ara_jax.sim.simulate import reference_peak_torque
from ara_jax.tune.tune import Programs, Scored, _compiled, regret

SHIPPED = "experiments/tuned/tune_actuated_cvar.json"  # written before envelopes existed
ACTUATED = {"actuator": {"tau_max": [200.0, 115.0]}, "sim": {"t_final": 4.0, "settle_time": 1.0}}


def _block(env_axes=(("plant.payload_mass", 0.0, 2.6), ("disturbance.coulomb", 15.0, 40.0))):
    """An envelope block as ``tune`` writes it, from a small grid's numbers (made by hand)."""
    n = 4
    tuned = np.array([[1.0, 2.0], [2.0, 2.0], [3.0, 1.0], [1.0, 1.0]])
    base = np.array([[2.0, 2.0], [1.0, 4.0], [3.0, 2.0], [9.0, 9.0]])
    feasible = np.array([True, True, True, False])
    per = compare(tuned, base, feasible)
    return {
        "axes": [{"key": k, "start": a, "stop": b, "num": 2, "unit": ""} for k, a, b in env_axes],
        "baseline": "config",
        "metric": "rms_error_settled",
        "scenarios": n,
        "feasible": 3,
        "compared": 3,
        "joints": [{k: per[k][j] for k in per} for j in range(2)],
        "worse_fraction": 1 / 3,
        "grid": {
            "values": [[0.0, 15.0], [0.0, 40.0], [2.6, 15.0], [2.6, 40.0]],
            "feasible": feasible.tolist(),
            "margin": [0.5, 0.2, 0.1, -0.1],
            "tuned": tuned.tolist(),
            "baseline": base.tolist(),
        },
    }


@pytest.mark.check
def test_compare_by_hand():
    tuned = np.array([[1.0, 2.0], [2.0, 2.0], [3.0, 1.0], [1.0, 1.0]])
    base = np.array([[2.0, 2.0], [1.0, 4.0], [3.0, 2.0], [9.0, 9.0]])
    per = compare(tuned, base, np.array([True, True, True, False]))
    # ratios over the three counted: joint 1 [0.5, 2, 1], joint 2 [1, 0.5, 0.5]
    assert per["median"] == [1.0, 0.5] and per["worst"] == [2.0, 1.0]
    np.testing.assert_allclose(per["worse_fraction"], [1 / 3, 0.0])  # a ratio of 1 is not worse
    np.testing.assert_allclose(per["p95"], [np.percentile([0.5, 2, 1], 95), 0.95])
    one = compare(tuned[:, 0], base[:, 0])
    assert one["worst"] == 2.0 and isinstance(one["median"], float)
    assert compare(tuned, base, np.zeros(4, bool))["median"] is None


@pytest.mark.check
def test_envelope_block_round_trips_through_tuned_json_and_validate(tmp_path):
    doc = gains_from_config(resolve({}))
    doc["envelope"] = _block()
    path = write_gains(tmp_path / "tuned.json", doc)
    back = load_gains(path)
    assert back["envelope"] == json.loads(json.dumps(doc["envelope"]))
    assert main(["validate", str(path)]) == 0
    # Each broken field is named.
    for change, expect in [
        (lambda e: e["axes"][0].update(stop=-1.0), "envelope.axes[0]: expected start < stop"),
        (lambda e: e["joints"][1].update(worse_fraction=1.5), "envelope.joints[1].worse_fraction"),
        (lambda e: e.pop("metric"), "envelope.metric: missing field"),
        (lambda e: e.update(feasible=9), "envelope: expected scenarios >= feasible >= compared"),
        (lambda e: e["grid"]["tuned"].pop(), "envelope.grid.tuned: expected a list of 4 rows"),
    ]:
        bad = copy.deepcopy(doc)
        change(bad["envelope"])
        with pytest.raises(ConfigError) as err:
            validate_gains(bad, "t")
        assert any(expect in m for m in err.value.problems), (expect, err.value.problems)


@pytest.mark.check
def test_older_tuned_json_without_envelope_reads_as_before():
    doc = load_gains(SHIPPED)
    assert "envelope" not in doc
    raw = tomllib.loads(open("experiments/tune_actuated.toml").read())
    raw.pop("tune")
    cfg = resolve(apply_gains(raw, doc))
    assert envelope_check(doc, cfg) == (None, None)  # nothing to check, no warning
    np.testing.assert_array_equal(cfg["controller.Kp"], doc["controller"]["Kp"])


@pytest.mark.check
def test_the_warning_names_a_lane_just_outside_and_not_one_just_inside():
    doc = {"envelope": _block()}
    inside, msg = envelope_check(doc, resolve({"plant": {"payload_mass": 2.59}}))
    assert inside.tolist() == [True] and msg is None
    inside, msg = envelope_check(doc, resolve({"plant": {"payload_mass": 2.61}}))
    assert inside.tolist() == [False]
    assert "plant.payload_mass 0.01 kg above 2.6 kg" in msg and "coulomb" not in msg.split(": ")[-1]
    inside, msg = envelope_check(doc, resolve({"disturbance": {"coulomb": [15.0, 14.5]}}))
    assert not inside[0] and "disturbance.coulomb 0.5 N m below 15 N m" in msg  # any joint's
    # A sweep: each lane by its own value; the axes a sweep leaves alone from the config.
    raw = {"sweep": {"mode": "grid", "axes": {"plant.payload_mass": {"values": [2.5, 2.6, 2.7]}}}}
    cfg = resolve({})
    spec = parse_sweep(raw, cfg)
    inside, msg = envelope_check(doc, cfg, spec, spec.values())
    assert inside.tolist() == [True, True, False]
    assert msg.startswith("--gains: 1 of 3 lanes lie outside the gains' envelope")


@pytest.mark.check
def test_feasible_grid_is_reference_peak_torque_against_tau_max():
    cfg = resolve(ACTUATED)
    env = parse_envelope(
        {"axes": {"plant.payload_mass": {"start": 0.0, "stop": 3.5, "num": 8}}},
        parse_sweep({"sweep": {}}, cfg),
        cfg,
    )
    base, axes, settings = sweep_base(cfg, env), sweep_axes(cfg, env, "e"), sim_settings(cfg)
    feas = feasible_grid(base, axes, env.values(), settings)
    for i in (0, 5):
        sc = build(apply_axes(base, axes, jnp.asarray(env.values()[i])), jnp.float64)
        np.testing.assert_allclose(feas.demand[i], reference_peak_torque(sc, settings), rtol=1e-12)
    assert np.all(feas.limit == [200.0, 115.0])
    f = feas.feasible
    assert f[0] and not f[-1] and np.all(np.diff(f.astype(int)) <= 0)  # heavier: only worse
    np.testing.assert_allclose(feas.margin, np.min(1 - feas.demand / feas.limit, axis=1))


@pytest.mark.check
def test_envelope_settings_name_their_field():
    for over, expect in [
        ({"envelope": {"axes": {"plant.payload_mass": {"start": 0.0}}}}, "tune.envelope.axes"),
        ({"envelope": {"axes": {}, "num": 3}}, "tune.envelope.axes: expected a table of axes"),
        ({"envelope": {"axes": {"plant.payload_mas": {"start": 0, "stop": 1}}}}, "payload_mas"),
        ({"regret_weight": 2.0}, "tune.regret_weight: only aggregate = 'regret' reads it"),
    ]:
        with pytest.raises(ConfigError) as e:
            problem(TUNE, **over)
        assert any(expect in p for p in e.value.problems), (expect, e.value.problems)
    # Without [tune.envelope]: the training ranges, a grid of 5 a side.
    _, spec = problem(TUNE)
    assert [(a.key, a.start, a.stop, a.num) for a in spec.envelope.axes] == [
        ("plant.payload_mass", 0.0, 2.0, 5),
        ("disturbance.coulomb", 15.0, 35.0, 5),
    ]


@pytest.mark.check
def test_a_missing_baseline_file_is_named(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text(TUNE.replace("[tune]\n", f"[tune]\nbaseline = '{tmp_path / 'nope.json'}'\n"))
    assert main(["validate", str(p)]) == 2


@pytest.mark.extended
def test_regret_is_one_at_the_baseline_and_its_gradient_is_central_differences():
    """The no-regret objective in float64: at the config's own gains every scenario's ratio is 1
    (the baseline is those gains), and its forward-mode gradient matches central differences."""
    text = TUNE.replace('precision = "float32"', "x64 = true").replace(
        "t_final = 0.5", "t_final = 0.2"
    )
    text += "\n[disturbance]\nsign = 'tanh'\nsign_width = 0.2\n"
    params = ["controller.rbf.gamma_M", "controller.Kp"]
    raw, spec = problem(
        text, params=params, gradient="forward", train_sign_width=0.2, aggregate="regret",
        regret_weight=10.0,
    )  # fmt: skip
    base = baseline_losses(raw, spec)
    assert base["train"].shape == (4, 2) and np.all(base["train"] > 0)
    prob = make_problem(raw, spec, baseline=base).problem
    assert isinstance(prob.batches["train"], Scored)
    prob.min_lanes = prob.min_lanes_gradient = 1
    loss_j, vg_j, _ = _compiled(prob, programs=Programs(threads=1))
    train = prob.batches["train"]
    th = {k: jnp.asarray(v, jnp.float64) for k, v in prob.theta0.items()}
    np.testing.assert_allclose(loss_j(th, train), 1.0, rtol=1e-9)
    # Away from the baseline, where some joint is worse (the hinge is on) and some better.
    th = {**th, "controller.Kp": th["controller.Kp"] + jnp.array([0.6, -0.6])}
    val, g = vg_j(th, train)
    per = prob.parts_fn()(th, train.scenarios) / train.baseline
    assert np.any(per > 1) and np.any(per < 1)
    np.testing.assert_allclose(val, jnp.mean(regret(per * train.baseline, train.baseline)))
    assert set(g) == set(params)
    assert_central_differences(loss_j, g, th, train, atol=1e-10)


def test_envelope_command_and_the_sweep_column(tmp_path, capsys):
    cfgp = tmp_path / "c.toml"
    cfgp.write_text(
        "[actuator]\ntau_max = [200.0, 115.0]\n[sim]\nt_final = 0.2\nsettle_time = 0.1\n"
        'save_dt = 0.01\nprecision = "float32"\n[sweep]\nmode = "grid"\n[sweep.axes]\n'
        '"plant.payload_mass" = { values = [2.5, 2.7] }\n'
    )
    out = tmp_path / "env"
    args = ["envelope", str(cfgp), "--axis", "plant.payload_mass=0:6:7", "--set", "sim.t_final=10"]
    assert main([*args, "--out", str(out)]) == 0
    said = capsys.readouterr().err
    assert "feasible: " in said and (out / "envelope.png").stat().st_size > 10_000
    rows = (out / "envelope.csv").read_text().splitlines()
    assert rows[0].startswith("plant.payload_mass,demand_tau_1") and len(rows) == 8
    assert rows[1].endswith("true") and rows[-1].endswith("false")  # 0 kg yes, 6 kg no
    assert main(["envelope", str(cfgp), "--axis", "plant.payload_mass=0"]) == 2
    assert "--axis: expected KEY=START:STOP" in capsys.readouterr().err
    # A sweep with gains that have an envelope: the notice, and the in_envelope column.
    doc = gains_from_config(resolve({}))
    doc["envelope"] = _block()
    gains = write_gains(tmp_path / "tuned.json", doc)
    sw = tmp_path / "sw"
    assert main(["sweep", str(cfgp), "--gains", str(gains), "--out", str(sw), "--no-plots"]) == 0
    assert "1 of 2 lanes lie outside the gains' envelope" in capsys.readouterr().err
    header, *body = (sw / "results.csv").read_text().splitlines()
    assert header.split(",")[-1] == "in_envelope"
    assert [r.split(",")[-1] for r in body] == ["true", "false"]
    units = json.loads((sw / "manifest.json").read_text())["units"]
    assert units["in_envelope"] == ""


@pytest.mark.check
def test_a_free_base_needs_more_thrust_leaning_into_its_wind():
    """On a free base the limits are the rotors': every rotor's peak thrust held against a
    steady side wind F is the still-air peak times |(W, F)| / W, W the robot's weight."""
    cfg = resolve({"base": {"preset": "heavy"}, "sim": {"t_final": 1.0, "settle_time": 0.5}})
    env = parse_envelope(
        {"axes": {"wind.force[0]": {"start": 0.0, "stop": 60.0, "num": 3}}},
        parse_sweep({"sweep": {}}, cfg),
        cfg,
    )
    base = sweep_base(cfg, env)
    feas = feasible_grid(base, sweep_axes(cfg, env, "e"), env.values(), sim_settings(cfg))
    assert feas.names[:3] == ("tau_1", "tau_2", "thrust_1") and len(feas.names) == 2 + 8
    np.testing.assert_allclose(feas.demand[:, :2], feas.demand[[0, 0, 0], :2], rtol=1e-12)
    from ara_jax.model.floating import total_mass
    from ara_jax.sim.params import build_free

    robot = build_free(base, jnp.float64).robot
    W = float(total_mass(robot) * robot.g)
    for i, F in enumerate((0.0, 30.0, 60.0)):
        np.testing.assert_allclose(
            feas.demand[i, 2:], feas.demand[0, 2:] * np.hypot(W, F) / W, rtol=1e-12
        )
    assert np.all(feas.limit[:, 2:] == 55.0) and np.all(np.isinf(feas.limit[:, :2]))


@pytest.mark.extended
def test_a_free_base_regrets_its_end_effector_and_each_joint():
    """A free base's loss in parts: the end effector's loss itself, then each joint's settled
    integral of e^2 over the saved samples (the joint metrics' settled RMS, squared, times the
    settled span)."""
    from ara_jax.sim.free_flight import free_outcome
    from ara_jax.sim.free_metrics import joint_metrics
    from ara_jax.sim.params import build_free
    from ara_jax.tune.tune import LossSpec, free_loss, free_parts

    cfg = resolve(
        {"base": {"preset": "heavy"}, "sim": {"t_final": 0.4, "settle_time": 0.2,
                                               "save_dt": 0.02, "x64": True}}
    )  # fmt: skip
    sc = build_free(sweep_base(cfg, parse_sweep({"sweep": {}}, cfg)), jnp.float64)
    settings, spec = sim_settings(cfg), LossSpec()
    parts = np.asarray(free_parts(sc, settings, spec))
    assert parts.shape == (3,)
    np.testing.assert_allclose(parts[0], free_loss(sc, settings, spec), rtol=1e-12)
    m, tr = free_outcome(sc, settings)
    settled = int(np.sum(np.asarray(tr.t) >= 0.2 - 1e-9))
    rms = np.asarray(joint_metrics(tr, sc, 0.2)["rms_error_settled"])
    np.testing.assert_allclose(parts[1:], rms**2 * settled * 0.02, rtol=1e-10)
    assert np.all(parts[1:] > 0)
