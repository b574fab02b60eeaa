"""Batched sweeps (issue: sweeps over thousands of scenarios)."""

import csv
import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
from helpers import command_environment

from ara_jax.app.main import main
from ara_jax.app.run import run
from ara_jax.app.sweep import run_sweep
from ara_jax.batch import run as sweep_run
from ara_jax.config.load import load_config
from ara_jax.config.schema import resolve
from ara_jax.config.sweep import parse_sweep

# One pytest-xdist worker runs this group: its tests share compiled programs in-process.
pytestmark = pytest.mark.xdist_group("sweeps")

# Plain float32 where a test is not about precision: its programs compile in half the time of
# the compensated default's; the split-independence tests below name each precision.
SIM = """
[sim]
t_final = 0.3
save_dt = 0.01
settle_time = 0.1
precision = "float32"
"""

GRID = (
    SIM
    + """
[sweep]
mode = "grid"
chunk_size = 4
[sweep.axes]
"plant.payload_mass" = { start = 0.0, stop = 2.0, num = 3 }
"disturbance.coulomb[1]" = { values = [10.0, 40.0] }
"controller.rbf.width" = { values = [3.0, 14.0] }
"""
)

RANDOM = (
    SIM
    + """
[sweep]
mode = "random"
samples = 9
seed = 7
chunk_size = 4
[sweep.axes]
"plant.payload_mass" = { start = 0.0, stop = 2.0 }
"controller.Kp" = { start = 30.0, stop = 300.0, log = true }
"controller.rbf.nodes" = { values = [3, 5, 7] }
"""
)


def load(text):
    import tomllib

    raw = tomllib.loads(text)
    cfg = resolve(raw)
    return raw, cfg, parse_sweep(raw, cfg)


def single_run(*overrides):
    """Metrics of one single run (`ara-jax simulate` path) at the SIM horizon, in float64."""
    base = ["sim.t_final=0.3", "sim.save_dt=0.01", "sim.settle_time=0.1", "sim.x64=true"]
    return run(load_config(None, [*base, *overrides]), save_trajectory=False).metrics


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.check
def test_grid_scenarios():
    _, _, spec = load(GRID)
    v = spec.values()
    assert v.shape == (12, 3)
    assert sorted(set(v[:, 0])) == [0.0, 1.0, 2.0]
    # C order: the last axis varies fastest.
    np.testing.assert_array_equal(v[:4], [[0, 10, 3], [0, 10, 14], [0, 40, 3], [0, 40, 14]])
    assert len({tuple(r) for r in v}) == 12


@pytest.mark.check
def test_random_scenarios_seeded():
    _, _, spec = load(RANDOM)
    a, b = spec.values(), spec.values()
    np.testing.assert_array_equal(a, b)
    assert a.shape == (9, 3)
    assert np.all((a[:, 0] >= 0) & (a[:, 0] <= 2)) and np.all((a[:, 1] >= 30) & (a[:, 1] <= 300))
    assert set(a[:, 2]) <= {3.0, 5.0, 7.0}
    _, _, spec2 = load(RANDOM.replace("seed = 7", "seed = 8"))
    assert not np.array_equal(spec2.values(), a)
    # Log axis: samples spread in log space (about half below the geometric mean).
    _, _, big = load(RANDOM.replace("samples = 9", "samples = 4000"))
    lv = big.values()[:, 1]
    assert 0.45 < np.mean(lv < np.sqrt(30 * 300)) < 0.55


def test_rows_equal_single_runs(tmp_path):
    """float64, so that vmap's different fusion cannot hide a real difference."""
    raw, cfg, spec = load(GRID.replace('precision = "float32"', 'precision = "float64"'))
    res = run_sweep(cfg, spec, tmp_path / "s", progress=False)
    rows = read_csv(tmp_path / "s" / "results.csv")
    assert len(rows) == 12
    for i in (0, 5, 11):
        mass, coul, width = spec.values()[i]
        single = single_run(
            f"plant.payload_mass={mass}",
            f"disturbance.coulomb=[25.0, {coul}]",
            f"controller.rbf.width={width}",
        )
        for name in ("rms_error", "rms_error_settled", "max_abs_torque", "torque_variation",
                     "max_abs_error"):  # fmt: skip
            for j in range(2):
                np.testing.assert_allclose(
                    float(rows[i][f"{name}_{j + 1}"]), single[name][j], rtol=1e-9
                )
                np.testing.assert_allclose(res.metrics[name][i, j], single[name][j], rtol=1e-9)
        assert rows[i]["status"] == "ok"
        assert float(rows[i]["plant.payload_mass"]) == mass


def test_nodes_axis_masks_nodes():
    raw, cfg, spec = load(RANDOM.replace('precision = "float32"', 'precision = "float64"'))
    res = run_sweep(cfg, spec, None, progress=False)
    v = spec.values()
    i = int(np.argmax(v[:, 2] == 3.0))
    single = single_run(
        f"plant.payload_mass={v[i, 0]}", f"controller.Kp={v[i, 1]}", "controller.rbf.nodes=3"
    )
    np.testing.assert_allclose(res.metrics["rms_error"][i], single["rms_error"], rtol=1e-9)
    j = int(np.argmax(v[:, 2] == 7.0))
    assert abs(res.metrics["rms_error"][j, 0] - res.metrics["rms_error"][i, 0]) > 0


@pytest.mark.optimized
def test_sweep_compiles_once(tmp_path):
    # A settle time of its own: a structure no other test has built in this process.
    text = GRID.replace("settle_time = 0.1", "settle_time = 0.1234")
    raw, cfg, spec = load(text.replace("chunk_size = 4", "chunk_size = 2"))
    before = sweep_run._CHUNK_PROGRAM._cache_size()
    res = run_sweep(cfg, spec, None, progress=False)  # 6 chunks
    assert sweep_run._CHUNK_PROGRAM._cache_size() - before == 1
    # Another sweep of the same structure (other values, another chunk size) reuses the program.
    text = text.replace("stop = 2.0, num = 3", "stop = 1.0, num = 3")
    raw, cfg, spec = load(text.replace("chunk_size = 4", "chunk_size = 5"))
    again = run_sweep(cfg, spec, None, progress=False)
    assert sweep_run._CHUNK_PROGRAM._cache_size() - before == 1
    assert not np.array_equal(again.metrics["rms_error"], res.metrics["rms_error"])


class Interrupted(Exception):
    """Raised from a progress callback: the run stops there, as a killed one would."""


def stop_after(n):
    def on_progress(index, done):
        if done >= n:
            raise Interrupted(index)

    return on_progress


@pytest.mark.optimized
def test_resume_after_interruption_is_identical(tmp_path, capsys):
    cfg_path = tmp_path / "g.toml"
    cfg_path.write_text(GRID.replace("chunk_size = 4", "chunk_size = 2"))
    full = tmp_path / "full"
    assert main(["sweep", str(cfg_path), "--out", str(full), "--no-plots"]) == 0
    part = tmp_path / "part"
    raw, cfg, spec = load(cfg_path.read_text())
    with pytest.raises(Interrupted):
        run_sweep(cfg, spec, part, progress=False, on_chunk=stop_after(2))
    assert len(list((part / "chunks").glob("chunk_*.npz"))) == 2
    assert not (part / "results.csv").exists()
    (part / "chunks" / ".chunk_00003.npz.abc.tmp").write_bytes(b"half-written")
    capsys.readouterr()
    assert main(["sweep", str(cfg_path), "--out", str(part), "--no-plots"]) == 0
    assert (part / "results.csv").read_text() == (full / "results.csv").read_text()
    err = capsys.readouterr().err
    assert "resuming: 2 of 6 chunks already on disk" in err
    assert "4 chunks computed" in err and "2 skipped (finished by an earlier run)" in err
    manifest = json.loads((part / "manifest.json").read_text())
    assert manifest["chunks"] == {"computed": 4, "skipped": 2}
    assert manifest["scenarios_per_s"] > 0

    # A finished sweep run again says so and leaves its records alone.
    before = {f: (part / f).read_bytes() for f in ("manifest.json", "results.csv")}
    assert main(["sweep", str(cfg_path), "--out", str(part), "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "already finished: 12 scenarios (12 ok, 0 diverged, 0 non-finite)" in err
    assert "{" not in err  # words, not a Python dict
    assert {f: (part / f).read_bytes() for f in before} == before


def test_changed_config_refuses_to_resume(tmp_path, capsys):
    cfg_path = tmp_path / "g.toml"
    cfg_path.write_text(GRID)
    out = tmp_path / "o"
    assert main(["sweep", str(cfg_path), "--out", str(out), "--no-plots"]) == 0
    cfg_path.write_text(GRID.replace("num = 3", "num = 4"))
    assert main(["sweep", str(cfg_path), "--out", str(out), "--no-plots"]) == 2
    assert "different config" in capsys.readouterr().err
    assert (
        main(
            [
                "sweep",
                str(tmp_path / "g.toml"),
                "--set",
                "plant.payload_mass=0.5",
                "--out",
                str(out),
                "--no-plots",
            ]
        )
        == 2
    )


def _sweep_subprocess(cfg_path, out, env_extra, *extra):
    """The command in a process of its own. It inherits the suite's XLA options and compile
    level (tests/conftest.py: one LLVM module on the one core of its pytest-xdist worker, whose
    affinity it inherits, and the cheaper compile) and adds its own; ``env_extra`` on top."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", **env_extra}
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ara_jax",
            "sweep",
            str(cfg_path),
            "--out",
            str(out),
            "--no-plots",
            *extra,
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


PRECISIONS = [
    "compensated",
    pytest.param("float32", marks=pytest.mark.slow),
    pytest.param("float64", marks=pytest.mark.slow),
]


def _with_precision(precision):
    return RANDOM.replace('precision = "float32"', f'precision = "{precision}"')


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _same_results(a_path, b_path, n):
    """Two results.csv files hold the same n rows, byte for byte."""
    a, b = read_csv(a_path), read_csv(b_path)
    assert len(a) == len(b) == n
    assert a_path.read_bytes() == b_path.read_bytes()


@pytest.mark.extended
@pytest.mark.parametrize("precision", PRECISIONS)
def test_four_devices_and_two_processes_equal_one(tmp_path, precision):
    """The same results.csv, bit for bit, on one host device, on 4 host devices (the group
    kernel) and in two processes that each run half of every chunk; the three runs share the
    one-device reference (one command process fewer than a test each)."""
    import json

    cfg_path = tmp_path / "r.toml"
    # A 0.1 s horizon: the splits are what is under test, and each of the four processes runs
    # its 9 scenarios in a third of the time of RANDOM's 0.3 s.
    text = _with_precision(precision).replace("t_final = 0.3", "t_final = 0.1")
    cfg_path.write_text(text.replace("settle_time = 0.1", "settle_time = 0.05"))
    port = _free_port()
    procs = [
        _sweep_subprocess(
            cfg_path,
            tmp_path / "mp",
            {},
            "--coordinator",
            f"127.0.0.1:{port}",
            "--num-processes",
            "2",
            "--process-id",
            str(i),
        )
        for i in range(2)
    ]
    one = _sweep_subprocess(cfg_path, tmp_path / "one", {})
    four = _sweep_subprocess(
        cfg_path,
        tmp_path / "four",
        {"XLA_FLAGS": os.environ["XLA_FLAGS"] + " --xla_force_host_platform_device_count=4"},
    )
    for p in (*procs, one, four):
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    man = json.loads((tmp_path / "four" / "manifest.json").read_text())
    assert len(man["devices"]) == 4
    assert man["precision"] == precision
    _same_results(tmp_path / "one" / "results.csv", tmp_path / "four" / "results.csv", 9)
    manifest = json.loads((tmp_path / "mp" / "manifest.json").read_text())
    assert manifest["processes"] == 2
    # The command's processes run with XLA's small-loop option, and say so.
    assert "xla_cpu_small_while_loop_byte_threshold" in manifest["xla_flags"]
    _same_results(tmp_path / "mp" / "results.csv", tmp_path / "one" / "results.csv", 9)


BAD_SPECS = [
    ('"controller.kpp" = { values = [1.0] }', "sweep.axes.controller.kpp", "did you mean"),
    ('"sim.dt" = { values = [1e-4, 2e-4] }', "sweep.axes.sim.dt", "structural"),
    ('"plant.model" = { values = [1.0] }', "sweep.axes.plant.model", "structural"),
    ('"controller.kind" = { values = [1.0] }', "sweep.axes.controller.kind", "unknown [1.0]"),
    (
        '"controller.kind" = { start = 0.0, stop = 1.0, num = 2 }',
        "sweep.axes.controller.kind",
        "a structural axis takes values",
    ),
    (
        '"plant.payload_mass" = { start = 0.0, stop = 1.0, num = 0 }',
        "sweep.axes.plant.payload_mass",
        "empty range",
    ),
    ('"plant.payload_mass" = { values = [] }', "sweep.axes.plant.payload_mass", "non-empty"),
    (
        '"plant.payload_mass" = { start = 0.0, stop = 1.0 }',
        "sweep.axes.plant.payload_mass",
        "a grid axis needs num",
    ),
    (
        '"plant.payload_mass" = { values = [-1.0, 1.0] }',
        "sweep.axes.plant.payload_mass",
        "out of range",
    ),
    (
        '"controller.rbf.width" = { values = [0.0, 1.0] }',
        "sweep.axes.controller.rbf.width",
        "out of range",
    ),
    (
        '"controller.Kp[5]" = { values = [1.0] }',
        "sweep.axes.controller.Kp[5]",
        "index out of range",
    ),
    ('"plant.m" = { values = [1.0] }', "sweep.axes.plant.m", "not a field"),
    ('"controller.rbf.nodes" = { values = [2, 9] }', "sweep.axes.controller.rbf.nodes", "1..7"),
    ('"plant.p[2]" = { values = [1.0, 5.0] }', "sweep.axes.plant.p[2]", "positive definite"),
    (
        '"plant.payload_mass" = { start = 1.0, stop = 2.0, num = 2, log = true, step = 1 }',
        "sweep.axes.plant.payload_mass",
        "unknown field",
    ),
]


@pytest.mark.check
@pytest.mark.parametrize("axis,key,expect", BAD_SPECS)
def test_bad_sweep_spec_exits_2(tmp_path, capsys, axis, key, expect):
    p = tmp_path / "bad.toml"
    p.write_text(SIM + "[sweep]\nchunk_size = 4\n[sweep.axes]\n" + axis + "\n")
    assert main(["sweep", str(p), "--out", str(tmp_path / "o"), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert key in err and expect in err, err
    assert not (tmp_path / "o" / "results.csv").exists()


@pytest.mark.check
def test_bad_sweep_table_keys(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(SIM + "[sweep]\nmode = 'lattice'\nchunksize = 3\n")
    assert main(["sweep", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "sweep.mode" in err and "sweep.chunksize" in err


@pytest.mark.extended
def test_plots_and_manifest(tmp_path):
    p = tmp_path / "g.toml"
    p.write_text(GRID)
    out = tmp_path / "o"
    assert main(["sweep", str(p), "--out", str(out)]) == 0
    import json

    man = json.loads((out / "manifest.json").read_text())
    assert man["scenarios"] == 12 and man["versions"]["jax"]
    assert man["scenarios_per_s"] > 0
    pngs = sorted(x.name for x in out.glob("*.png"))
    assert any("heatmap" in n for n in pngs) and any("_vs_" in n for n in pngs)
    assert man["units"]["plant.payload_mass"] == "kg"
    assert man["units"]["disturbance.coulomb[1]"] == "N m"
    assert man["units"]["rms_torque_1"] == "N m" and man["units"]["status"] == ""
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert set(man["units"]) == set(header)
    # Any metric can be drawn; a random-mode sweep gets scatter plots; a bad name is refused.
    assert main(["sweep", str(p), "--out", str(out), "--metric", "torque_variation"]) == 0
    assert (out / "torque_variation_1_heatmap.png").stat().st_size > 1000
    r = tmp_path / "r.toml"
    r.write_text(RANDOM)
    assert main(["sweep", str(r), "--out", str(tmp_path / "r"), "--metric", "rms_torque"]) == 0
    assert (tmp_path / "r" / "rms_torque_2_scatter.png").stat().st_size > 1000


@pytest.mark.check
def test_bad_plot_metric_exits_2(tmp_path, capsys):
    p = tmp_path / "g.toml"
    p.write_text(GRID)
    assert main(["sweep", str(p), "--out", str(tmp_path / "o"), "--metric", "rms"]) == 2
    err = capsys.readouterr().err
    assert "--metric: expected one of rms_error," in err
    assert not (tmp_path / "o").exists()
    assert main(["sweep", str(p), "--out", str(tmp_path / "o"), "--threads", "0"]) == 2
    assert "--threads: expected an integer >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_plots_read_at_realistic_sizes(tmp_path):
    """An 80 x 50 grid: at most 10 tick labels an axis, units on the axes and the colour bar, a
    colour bar instead of a 50-entry legend, the diverged cells explained in words."""
    from ara_jax.app.sweep_plots import MAX_TICKS, plot_heatmap, plot_metric_lines

    m, c = np.meshgrid(np.linspace(0, 2, 80), np.linspace(10, 40, 50), indexing="ij")
    values = np.stack([m.ravel(), c.ravel()], 1)
    y = 0.01 + 0.005 * values[:, 0]
    ok = np.ones(len(y), bool)
    ok[[3, 400, 2500]] = False
    names, units = ["plant.payload_mass", "disturbance.coulomb"], ["kg", "N m"]
    kw = dict(metric="rms_error_settled_1", units=units, metric_unit="rad")
    fig = plot_heatmap(values, y, ok, names, 0, 1, **kw)
    ax, cbar = fig.axes
    assert len(ax.get_xticklabels()) <= MAX_TICKS and len(ax.get_yticklabels()) <= MAX_TICKS
    assert ax.get_xlabel() == "plant.payload_mass (kg)"
    assert ax.get_ylabel() == "disturbance.coulomb (N m)"
    assert cbar.get_ylabel() == "rms_error_settled_1 (rad)"
    assert any("diverged" in t.get_text() for t in fig.texts)
    fig = plot_metric_lines(values, y, ok, names, 0, 1, **kw)
    ax, cbar = fig.axes
    assert ax.get_legend() is None and cbar.get_ylabel() == "disturbance.coulomb (N m)"
    assert ax.get_ylabel() == "rms_error_settled_1 (rad)"


def test_diverged_scenarios_marked(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text("""
[sim]
t_final = 6.0
dt = 4e-3
save_dt = 0.02
settle_time = 1.0
[sweep]
chunk_size = 4
[sweep.axes]
"controller.K[0]" = { values = [0.0, 20.0] }
""")
    out = tmp_path / "o"
    assert main(["sweep", str(p), "--out", str(out)]) == 0
    rows = read_csv(out / "results.csv")
    assert any(r["status"] == "diverged" for r in rows)
    for r in rows:
        if r["status"] != "ok":
            assert r["rms_error_settled_1"] == "nan" and float(r["t_diverged"]) > 0


STRUCTURAL = (
    SIM
    + """
[sweep]
mode = "grid"
chunk_size = 4
[sweep.axes]
"controller.kind" = { values = ["robust", "adaptive_rbf"] }
"plant.payload_mass" = { values = [0.0, 2.0] }
"disturbance.coulomb[1]" = { values = [10.0, 40.0] }
"""
)


@pytest.mark.extended
def test_structural_axis_is_one_results_csv(tmp_path, capsys):
    """Robust against adaptive RBF over payload x friction in one command: one program per
    kind, one results.csv with a controller.kind column, each row its kind's own sweep's."""
    p = tmp_path / "s.toml"
    p.write_text(STRUCTURAL)
    out = tmp_path / "o"
    before = sweep_run._CHUNK_PROGRAM._cache_size()
    assert main(["sweep", str(p), "--out", str(out)]) == 0
    assert sweep_run._CHUNK_PROGRAM._cache_size() - before <= 2  # at most one trace per combination
    rows = read_csv(out / "results.csv")
    assert len(rows) == 8
    assert list(rows[0])[:4] == [
        "index",
        "controller.kind",
        "plant.payload_mass",
        "disturbance.coulomb[1]",
    ]
    assert [r["controller.kind"] for r in rows] == ["robust"] * 4 + ["adaptive_rbf"] * 4
    for kind in ("robust", "adaptive_rbf"):
        alone = GRID_2x2.replace("[sweep]", f'[controller]\nkind = "{kind}"\n[sweep]')
        raw, cfg, spec = load(alone)
        res = run_sweep(cfg, spec, None, progress=False)
        mine = [r for r in rows if r["controller.kind"] == kind]
        for i, r in enumerate(mine):
            assert float(r["plant.payload_mass"]) == res.values[i, 0]
            assert float(r["rms_error_1"]) == float(res.metrics["rms_error"][i, 0])
    # The two controllers do differ, and the plots are per kind.
    assert rows[0]["rms_error_1"] != rows[4]["rms_error_1"]
    assert (out / "rms_error_settled_1_heatmap_controller.kind_robust.png").exists()
    for j in (1, 2):  # and both kinds in one figure
        assert (out / f"rms_error_settled_{j}_side_by_side.png").stat().st_size > 1000
    man = json.loads((out / "manifest.json").read_text())
    assert man["sweep"]["structure"][0]["choices"] == ["robust", "adaptive_rbf"]
    assert man["units"]["controller.kind"] == ""
    # An RBF key is fine when one of the kinds reads it; a bad structural value is refused.
    capsys.readouterr()
    args = ["sweep", str(p), "--set", "controller.rbf.width=10.0", "--out", str(tmp_path / "w")]
    assert main([*args, "--no-plots"]) == 0
    p.write_text(STRUCTURAL.replace('"robust", "adaptive_rbf"', '"robust", "fuzzy"'))
    assert main(["sweep", str(p), "--out", str(tmp_path / "x")]) == 2
    assert "sweep.axes.controller.kind: unknown ['fuzzy']" in capsys.readouterr().err


GRID_2x2 = (
    SIM
    + """
[sweep]
mode = "grid"
chunk_size = 4
[sweep.axes]
"plant.payload_mass" = { values = [0.0, 2.0] }
"disturbance.coulomb[1]" = { values = [10.0, 40.0] }
"""
)


@pytest.mark.extended
def test_float64_sweep_compiles_within_memory_under_the_commands_xla_options(tmp_path):
    """With the command's XLA options (small-loop kernels, 512-bit vectors), a float64 group of
    64 lanes made LLVM take over 20 GB; groups are 128 lanes now. The command's own process,
    capped at 6 GB of address space, finishes a float64 sweep."""
    cfg_path = tmp_path / "r.toml"
    cfg_path.write_text(_with_precision("float64"))
    cap = 6 * 1024**3
    args = [str(cfg_path), "--out", str(tmp_path / "o"), "--no-plots"]
    code = (
        "import resource, runpy, sys; "
        f"resource.setrlimit(resource.RLIMIT_AS, ({cap}, {cap})); "
        f"sys.argv = ['ara-jax', 'sweep', *{args!r}]; "
        "runpy.run_module('ara_jax', run_name='__main__')"
    )
    env = command_environment(JAX_PLATFORMS="cpu")
    r = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stderr[-2000:]
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["precision"] == "float64" and manifest["group_width"] == 128
    assert "xla_cpu_small_while_loop_byte_threshold" in manifest["xla_flags"]
