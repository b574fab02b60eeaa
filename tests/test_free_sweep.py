"""Sweeps of the whole aerial robot (``base.motion = "free"``): each row of results.csv is the
single run of its scenario, a diverged scenario is marked as on a prescribed base, and the
columns are the free base's metrics with their units."""

import csv
import json
import tomllib

import numpy as np
import pytest
from helpers import FREE_PD, assert_central_differences

from ara_jax.app.main import main
from ara_jax.app.run import run
from ara_jax.app.sweep import run_sweep
from ara_jax.config.schema import apply_override, resolve
from ara_jax.config.sweep import parse_sweep
from ara_jax.sim.free_metrics import FREE_JOINT_METRICS, FREE_METRIC_UNITS, FREE_SWEEP_METRICS

# helpers.FREE_PD at a 1 ms step for 0.3 s, with a bound the strongest wind crosses.
FREE = FREE_PD.replace("t_final = 0.2", "t_final = 0.3\ndt = 1e-3") + "position_bound = 0.5\n"

SWEEP = """
[sweep]
mode = "grid"
save_trajectories = 2
[sweep.axes]
"plant.payload_mass" = { values = [0.0, 2.0] }
"wind.force[0]" = { values = [0.0, 10.0, 3000.0] }
"""


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.extended
def test_free_sweep_rows_are_the_single_runs(tmp_path):
    """float64: every metric of a row equals ``ara-jax simulate``'s run of its scenario to 1e-9
    (vmap's other fusion cannot hide a difference at this tolerance); 3000 N of wind drives the
    body past sim.position_bound: diverged, its metrics NaN, t_diverged the first sample past."""
    raw = tomllib.loads(FREE + SWEEP)
    cfg = resolve(raw)
    spec = parse_sweep(raw, cfg)
    res = run_sweep(cfg, spec, tmp_path / "s", progress=False)
    rows = _rows(tmp_path / "s" / "results.csv")
    assert len(rows) == 6
    cols = list(rows[0])
    assert cols[:3] == ["index", "plant.payload_mass", "wind.force[0]"]
    assert cols[-2:] == ["t_diverged", "status"]
    units = json.loads((tmp_path / "s" / "manifest.json").read_text())["units"]
    for name in FREE_SWEEP_METRICS:
        if name in FREE_JOINT_METRICS:
            assert f"{name}_1" in cols and f"{name}_2" in cols
        else:
            assert name in cols and units[name] == FREE_METRIC_UNITS[name]
    assert units["ee_error_rms_settled"] == "m" and units["max_abs_torque_2"] == "N m"
    one = tomllib.loads(FREE)
    for i, (mass, wind) in enumerate(spec.values()):
        r = apply_override(one, "plant.payload_mass", float(mass))
        m = run(resolve(apply_override(r, "wind.force", [float(wind), 0.0, 0.0])), False).metrics
        if wind > 1000:
            assert rows[i]["status"] == "diverged" and m["diverged"]
            assert float(rows[i]["t_diverged"]) == pytest.approx(m["t_diverged"])
            assert 0.0 < m["t_diverged"] < 0.3
            assert rows[i]["ee_error_max"] == "nan" and rows[i]["rms_error_settled_1"] == "nan"
            continue
        assert rows[i]["status"] == "ok" and rows[i]["t_diverged"] == "nan"
        for name in FREE_SWEEP_METRICS:
            want = np.atleast_1d(np.asarray(m[name], float))
            got = np.atleast_1d(res.metrics[name][i])
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=name)
            if want.size == 1:
                assert float(rows[i][name]) == pytest.approx(want[0], rel=1e-12)
    assert res.status.count("diverged") == 2
    # The first two scenarios' trajectories, the body's among them.
    tr = np.load(tmp_path / "s" / "trajectories.npz")
    assert tr["base_p"].shape == (2, 7, 3) and tr["thrust"].shape[:2] == (2, 7)
    np.testing.assert_allclose(tr["base_p"][:, 0], [[0.0, 0.0, 2.0]] * 2)


@pytest.mark.extended
def test_free_sweep_from_the_command(tmp_path, capsys):
    """The command: a whole robot's metric drawn (one figure per axis pair, not per joint); a
    prescribed base's metric refused with one line naming what a free base reports."""
    cfg = tmp_path / "s.toml"
    # the settings and axes of the test above: its compiled program
    cfg.write_text(FREE + SWEEP.replace("save_trajectories = 2", "").replace(", 3000.0", ""))
    out = tmp_path / "o"
    assert main(["sweep", str(cfg), "--out", str(out), "--metric", "ee_error_max"]) == 0
    assert (out / "ee_error_max_heatmap.png").stat().st_size > 1000
    assert not list(out.glob("ee_error_max_1*"))
    assert len(_rows(out / "results.csv")) == 4
    # Without --metric: the whole robot's headline metrics, not the arm's joint errors.
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "d")]) == 0
    drawn = sorted(p.name for p in (tmp_path / "d").glob("*.png"))
    assert {d.split("_heatmap")[0].split("_vs_")[0] for d in drawn} == {
        "ee_error_rms_settled", "tilt_max"}, drawn  # fmt: skip
    assert "tilt_max_heatmap.png" in drawn
    capsys.readouterr()
    code = main(["sweep", str(cfg), "--out", str(tmp_path / "p"), "--metric", "torque_variation"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith(
        "ara-jax: error: --metric: base.motion = 'free' reports base_position_error"
    )


TUNE = """
[tune]
method = "cmaes"
params = ["flight.kx", "flight.kv", "controller.Kp"]
population = 8
steps = 2
t_final = 0.3
loss_from = 0.1
aggregate = "cvar"
pieces = 2
[tune.train]
mode = "random"
samples = 8
seed = 1
[tune.train.axes]
"plant.payload_mass" = { start = 0.0, stop = 2.0 }
"wind.force[0]" = { start = 0.0, stop = 10.0 }
[tune.validate]
mode = "grid"
[tune.validate.axes]
"plant.payload_mass" = { values = [0.0, 2.0] }
"wind.force[0]" = { values = [0.0, 10.0, 5.0] }
"""


@pytest.mark.extended
@pytest.mark.long
@pytest.mark.free_base_flags
def test_free_tuning_exports_flight_gains_that_reproduce_its_evaluation(tmp_path, capsys):
    """CMA-ES on the flight gains and the arm's together: tuned.json carries a ``flight`` block
    (the tuned kx, kv; kR, kW as configured), ``--gains`` applies it with no notice, and a sweep
    of the exported gains over the validation set gives the reported figures exactly."""
    from ara_jax.app.tuning import evaluate
    from ara_jax.config.gains import apply_gains, load_gains
    from ara_jax.config.tune import parse_tune

    cfg = tmp_path / "t.toml"
    cfg.write_text(FREE + TUNE)
    out = tmp_path / "o"
    assert main(["tune", str(cfg), "--out", str(out)]) == 0
    said = capsys.readouterr()
    assert "settled end-effector RMS error" in said.out and "notice" not in said.err
    doc = load_gains(out / "tuned.json")
    fl = doc["flight"]
    assert fl["kind"] == "geometric" and fl["arm_compensation"] == "static"
    assert fl["kR"] == [1500.0] * 3 and fl["kW"] == [200.0] * 3
    assert fl["kx"] != [72.0] * 3 and fl["kv"] != [25.2] * 3  # tuned
    after = doc["metrics"]["after"]["validate"]
    assert after["scenarios"] == 6 and after["diverged"] == 0
    raw = tomllib.loads(FREE + TUNE)
    spec = parse_tune(raw, resolve(raw))
    applied = apply_gains({k: v for k, v in raw.items() if k != "tune"}, doc)
    assert resolve(applied)["flight.kx"].tolist() == fl["kx"]
    again = evaluate(applied, spec.validate)
    for k in ("ee_error_rms_settled_median", "ee_error_rms_settled_worst", "tilt_max_worst"):
        assert again[k] == pytest.approx(after[k], rel=1e-12), k
    # The same file drives a simulation of the tuned robot without a notice.
    sim = tmp_path / "s"
    assert main(["simulate", str(cfg), "--gains", str(out / "tuned.json"), "--out", str(sim)]) == 0
    assert "notice" not in capsys.readouterr().err


@pytest.mark.parametrize(
    ("change", "line"),
    [
        ('gradient = "reverse"\nmethod = "gradient"', "tune.gradient: a free base's loop"),
        ("t_final = 0.33", "tune.t_final: a free base's loss reads the saved samples"),
        ('params = ["flight.kx", "flight.position"]', "tune.params: 'flight.position' is not"),
    ],
)
def test_bad_free_tuning_is_one_line(tmp_path, capsys, change, line):
    keys = tuple(ln.split(" = ")[0] + " = " for ln in change.splitlines())
    text = "\n".join(ln for ln in TUNE.splitlines() if not ln.startswith(keys))
    cfg = tmp_path / "t.toml"
    cfg.write_text(FREE + text.replace("[tune]\n", f"[tune]\n{change}\n", 1))
    assert main(["validate", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and line in err[0], err


def test_flight_gains_on_a_prescribed_base_are_refused(tmp_path, capsys):
    text = TUNE.replace('"wind.force[0]" = { start = 0.0, stop = 10.0 }', "")
    text = text.replace('"wind.force[0]" = { values = [0.0, 10.0, 5.0] }', "")
    cfg = tmp_path / "t.toml"
    cfg.write_text("[controller]\nkind = 'pd'\n" + text)
    assert main(["validate", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2, err  # a line for each flight key
    for key, e in zip(("flight.kx", "flight.kv"), err):
        assert f"tune.params: {key} needs base.motion = 'free'" in e


@pytest.mark.extended
@pytest.mark.long
@pytest.mark.free_base_flags
def test_free_forward_gradient_equals_finite_differences():
    """float64: the tuner's forward-mode gradient of the free base's loss (the flight gains and
    the arm's) against central differences, each component; and the loss's tracking term is
    the end effector's settled error of the single run (its RMS squared times the settled
    samples' span)."""
    import jax.numpy as jnp

    from ara_jax.config.tune import make_problem, parse_tune
    from ara_jax.tune import tune as tune_mod

    text = TUNE.replace('method = "cmaes"', 'method = "gradient"').replace(
        'aggregate = "cvar"', 'aggregate = "mean"\nweight_torque = 0.0\nweight_variation = 0.0'
    )
    raw = tomllib.loads(FREE + text)
    prob = make_problem(raw, parse_tune(raw, resolve(raw))).problem
    prob.min_lanes = prob.min_lanes_gradient = 1
    loss_j, vg_j, _ = tune_mod._compiled(prob, programs=tune_mod.Programs(threads=1))
    train = prob.batches["train"]
    th = {k: jnp.asarray(v, jnp.float64) for k, v in prob.theta0.items()}
    val, g = vg_j(th, train)
    np.testing.assert_allclose(val, loss_j(th, train), rtol=1e-12)
    assert set(g) == set(prob.theta0)
    assert_central_differences(loss_j, g, th, train, nonzero=False)  # kv[1]: y never moves
    assert abs(float(g["flight.kx"][0])) > 0 and abs(float(g["controller.Kp"][1])) > 0
    # The tracking term against the single run of the first training scenario.
    mass, wind = parse_tune(raw, resolve(raw)).train.values()[0]
    one = tomllib.loads(FREE)  # its sim.t_final, 0.3 s, is the training horizon too
    r = apply_override(one, "plant.payload_mass", float(mass))
    m = run(resolve(apply_override(r, "wind.force", [float(wind), 0.0, 0.0])), False).metrics
    settled = 5  # samples at 0.1, 0.15, ..., 0.3 s, every 0.05 s
    want = m["ee_error_rms_settled"] ** 2 * settled * 0.05
    losses = prob.losses_fn()(th, jax_tree_take(train, 1))
    assert float(losses[0]) == pytest.approx(want, rel=1e-10)


def jax_tree_take(tree, n):
    import jax

    return jax.tree_util.tree_map(lambda x: x[:n], tree)


@pytest.mark.check
def test_the_shipped_coupled_studies_are_their_configs_results():
    """experiments/tuned/coupled_hover*.json were made by the configs as shipped (the tuner's
    hash of the whole config): the co-tuned one carries its flight gains and its held-out grid
    of 1,000 scenarios, the prescribed-base one the arm's gains alone."""
    from ara_jax.config.gains import load_gains
    from ara_jax.config.load import load_raw
    from ara_jax.config.tune import tune_hash

    for name, flies in (("coupled_hover", True), ("coupled_hover_prescribed", False)):
        doc = load_gains(f"experiments/tuned/{name}.json")
        assert doc["provenance"]["tune_sha256"] == tune_hash(load_raw(f"experiments/{name}.toml"))
        assert ("flight" in doc) == flies, name
        if flies:
            held = doc["metrics"]["after"]["holdout"]
            assert held["scenarios"] == 1000 and held["diverged"] == 0
