"""Sweeps of the whole aerial robot (``base.motion = "free"``): each row of results.csv is the
single run of its scenario, a diverged scenario is marked as on a prescribed base, and the
columns are the free base's metrics with their units."""

import csv
import json
import tomllib

import numpy as np
import pytest

from ara_jax.app.main import main
from ara_jax.app.run import run
from ara_jax.app.sweep import run_sweep
from ara_jax.config.schema import apply_override, resolve
from ara_jax.config.sweep import parse_sweep
from ara_jax.sim.free_flight import FREE_JOINT_METRICS, FREE_METRIC_UNITS, FREE_SWEEP_METRICS

FREE = """
[plant]
model = "physical"
mount = [0.0, 0.0, -0.15]
payload_mass = 0.5
[disturbance]
coulomb = [0.0, 0.0]
[controller]
kind = "pd"
[base]
motion = "free"
[flight]
position = [0.0, 0.0, 2.0]
[sim]
t_final = 0.3
dt = 1e-3
save_dt = 0.05
settle_time = 0.1
position_bound = 0.5
"""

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
    capsys.readouterr()
    code = main(["sweep", str(cfg), "--out", str(tmp_path / "p"), "--metric", "torque_variation"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith("ara-jax: error: --metric: a free base reports base_position_error")
