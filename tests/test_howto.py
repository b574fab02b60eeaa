"""The "how to add" pages run as written: their files go into a copy of the package, their
commands run against it."""

from __future__ import annotations

import csv
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def page_files(page: Path) -> tuple[dict[str, str], list[list[str]]]:
    """A page's files (a fenced block whose first line is ``# file: PATH``; ``(append)`` after
    the path appends it) and its ``ara-jax`` commands, in order."""
    text = page.read_text()
    files: dict[str, str] = {}
    for body in re.findall(r"```\w*\n(.*?)```", text, flags=re.S):
        first, _, rest = body.partition("\n")
        m = re.match(r"# file: (\S+)( \(append\))?$", first.strip())
        if m:
            files[m.group(1) + (" +" if m.group(2) else "")] = rest
        m = re.match(r"# insert: (\S+), the last entry of (\w+)$", first.strip())
        if m:
            files[f"{m.group(1)} <{m.group(2)}"] = rest
    cmds = [shlex.split(ln)[1:] for body in re.findall(r"```sh\n(.*?)```", text, flags=re.S)
            for ln in body.splitlines() if ln.startswith("ara-jax ")]  # fmt: skip
    return files, cmds


def install(page: Path, where: Path) -> list[list[str]]:
    """The package copied to ``where``, the page's files written into it; its commands."""
    shutil.copytree(ROOT / "ara_jax", where / "ara_jax",
                    ignore=shutil.ignore_patterns("__pycache__"))  # fmt: skip
    files, cmds = page_files(page)
    for name, body in files.items():
        if " <" in name:  # a new last entry of a tuple literal NAME: tuple[...] = ( ... )
            rel, table = name.split(" <")
            path = where / rel
            text = path.read_text()
            start = text.index(f"\n{table}: ")
            end = text.index("\n)", start)  # the literal's closing line
            path.write_text(text[: end + 1] + body + text[end + 1 :])
            continue
        path = where / name.removesuffix(" +")
        if name.endswith(" +"):
            path.write_text(path.read_text() + body)
        else:
            path.write_text(body)
    return cmds


def run(args, where: Path):
    env = {"PYTHONPATH": str(where), "PATH": "/usr/bin:/bin", "HOME": str(Path.home())}
    env.update({k: v for k, v in os.environ.items() if k.startswith(("JAX_", "XLA_", "XDG_"))})
    return subprocess.run([sys.executable, "-m", "ara_jax", *args], cwd=where, env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip


def install_and_run(page: Path, where: Path) -> list:
    """:func:`install`, then each of the page's commands, each exiting 0; their results."""
    results = []
    for args in install(page, where):
        res = run(args, where)
        assert res.returncode == 0, (args, res.stderr[-3000:])
        results.append(res)
    return results


def test_the_controller_page_has_its_parts():
    files, cmds = page_files(ROOT / "docs" / "howto_controller.md")
    assert set(files) == {"ara_jax/control/pd_plus.py", "ara_jax/control/__init__.py +",
                          "pd_plus.toml"}  # fmt: skip
    assert [c[0] for c in cmds] == ["validate", "simulate"]


@pytest.mark.extended
@pytest.mark.long
def test_a_controller_kind_added_as_the_page_says_runs(tmp_path):
    install_and_run(ROOT / "docs" / "howto_controller.md", tmp_path)
    out = tmp_path / "out" / "pd_plus"
    for name in ("metrics.json", "trajectory.csv", "errors.png", "estimates.png"):
        assert (out / name).is_file(), name
    plus = json.loads((out / "metrics.json").read_text())["rms_error_settled"]
    # The law's point: with the reference's torque fed forward, the same PD gains track better
    # than PD with gravity compensation alone (the built-in kind, the same keys).
    res = run(["simulate", "pd_plus.toml", "--set", 'controller.kind="pd"', "--out", "out/pd"],
              tmp_path)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    pd = json.loads((tmp_path / "out" / "pd" / "metrics.json").read_text())["rms_error_settled"]
    assert all(a < 0.6 * b for a, b in zip(plus, pd)), (plus, pd)  # measured 0.42x
    # Its keys are the configuration's: a misspelt one is named with the suggestion.
    (tmp_path / "bad.toml").write_text('[controller]\nkind = "pd_plus"\nKpp = [1.0, 1.0]\n')
    res = run(["validate", "bad.toml"], tmp_path)
    assert res.returncode == 2 and "did you mean controller.Kp?" in res.stderr, res.stderr


def test_the_metric_page_has_its_parts():
    files, cmds = page_files(ROOT / "docs" / "howto_metric.md")
    assert set(files) == {"ara_jax/sim/metrics.py <METRICS"}
    assert [c[0] for c in cmds] == ["simulate"]


@pytest.mark.extended
@pytest.mark.long
def test_a_metric_added_as_the_page_says_is_reported_and_holds(tmp_path):
    for res in install_and_run(ROOT / "docs" / "howto_metric.md", tmp_path):
        assert "max_abs_torque_settled" in res.stdout  # the printed table's row
    out = tmp_path / "out" / "metric"
    m = json.loads((out / "metrics.json").read_text())
    assert m["units"]["max_abs_torque_settled"] == "N m"
    new, peak = np.asarray(m["max_abs_torque_settled"]), np.asarray(m["max_abs_torque"])
    with open(out / "trajectory.csv") as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["t"]) for r in rows])
    tau = np.array([[float(r[f"tau_{j}"]) for j in (1, 2)] for r in rows])
    sampled = np.abs(tau[t >= 2.0]).max(axis=0)  # the settle time of case 7.2: 2 s
    # Per step it sees at least what the saved samples show (within a sample's torque step),
    # never more than the whole run's peak; joint 1's peak is the start-up's, above it.
    assert np.all(new >= 0.98 * sampled) and np.all(new <= peak), (new, sampled, peak)
    assert new[0] < 0.99 * peak[0]


def test_the_base_page_has_its_parts():
    files, cmds = page_files(ROOT / "docs" / "howto_base.md")
    assert set(files) == {"ara_jax/model/circle.py", "ara_jax/model/__init__.py +", "circle.toml"}
    assert [c[0] for c in cmds] == ["validate", "simulate", "simulate"]


@pytest.mark.extended
@pytest.mark.long
def test_a_base_kind_added_as_the_page_says_runs(tmp_path):
    install_and_run(ROOT / "docs" / "howto_base.md", tmp_path)
    out = tmp_path / "out"
    for name in ("metrics.json", "trajectory.csv", "states.png"):
        assert (out / "circle" / name).is_file(), name
    circle = json.loads((out / "circle" / "metrics.json").read_text())
    still = json.loads((out / "still" / "metrics.json").read_text())
    # A circle of radius 0 is the base at rest: the fixed base's run on the same plant (another
    # route through the dynamics: the closed form against the floating base's).
    text = (tmp_path / "circle.toml").read_text()
    start, end = text.index("[base]"), text.index("[sim]")
    (tmp_path / "fixed.toml").write_text(text[:start] + text[end:])
    res = run(["simulate", "fixed.toml", "--out", "out/fixed"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    fixed = json.loads((out / "fixed" / "metrics.json").read_text())
    for key in ("rms_error_settled", "rms_torque", "max_abs_error"):
        np.testing.assert_allclose(still[key], fixed[key], rtol=1e-6, err_msg=key)
    # The turning centripetal acceleration (1.6 m/s^2) is a load on the arm: following the
    # reference needs more torque on both joints (measured +0.5% and +0.4%) and the controller
    # gives more (rms_torque), while the run differs from the base at rest's.
    ratio = np.divide(circle["reference_peak_torque"], fixed["reference_peak_torque"])
    assert np.all(ratio > 1.002), ratio
    assert np.all(np.greater(circle["rms_torque"], fixed["rms_torque"]))
    assert not np.allclose(circle["rms_error_settled"], fixed["rms_error_settled"], rtol=1e-3)
    # Its keys are the configuration's: a misspelt one is named with the suggestion, a value
    # out of its bound with the bound.
    (tmp_path / "bad.toml").write_text(
        '[plant]\nmodel = "physical"\n[base]\nmotion = "circle"\nradious = 1.0\n'
    )
    res = run(["validate", "bad.toml"], tmp_path)
    assert res.returncode == 2 and "did you mean base.radius?" in res.stderr, res.stderr
    (tmp_path / "neg.toml").write_text(
        '[plant]\nmodel = "physical"\n[base]\nmotion = "circle"\nradius = -1.0\n'
    )
    res = run(["validate", "neg.toml"], tmp_path)
    assert res.returncode == 2 and "base.radius" in res.stderr, res.stderr


def test_the_basis_page_has_its_parts():
    files, cmds = page_files(ROOT / "docs" / "howto_basis.md")
    assert set(files) == {"ara_jax/control/imq.py", "ara_jax/control/__init__.py +", "imq.toml"}
    assert [c[0] for c in cmds] == ["validate", "simulate", "simulate", "export", "export-c"]


@pytest.mark.extended
@pytest.mark.long
def test_a_basis_added_as_the_page_says_runs(tmp_path):
    install_and_run(ROOT / "docs" / "howto_basis.md", tmp_path)
    out = tmp_path / "out"
    settled = {
        b: np.asarray(json.loads((out / b / "metrics.json").read_text())["rms_error_settled"])
        for b in ("imq", "gaussian")
    }
    # Narrow nodes: the heavier tails track better than the Gaussians on both joints (measured
    # 0.82x and 0.76x), the kind the run used being the new one.
    assert np.all(settled["imq"] < 0.9 * settled["gaussian"]), settled
    # Wide nodes: both profiles are 1 - d2 / (2 b^2) to second order, and the runs agree (the
    # features' difference is below float32's resolution at b = 1000).
    for b in ("imq", "gaussian"):
        res = run(["simulate", "imq.toml", "--set", f'controller.rbf.basis="{b}"', "--set",
                   "controller.rbf.width=1000.0", "--out", f"out/wide_{b}"], tmp_path)  # fmt: skip
        assert res.returncode == 0, res.stderr[-3000:]
    wide = [json.loads((out / f"wide_{b}" / "metrics.json").read_text())["rms_error_settled"]
            for b in ("imq", "gaussian")]  # fmt: skip
    np.testing.assert_allclose(wide[0], wide[1], rtol=1e-5)
    # tuned.json names the basis, and the C written from it (the page's export-c) is the
    # basis's: its square roots, and step by step the JAX controller's (tests/test_export_c.py).
    doc = json.loads((out / "imq.json").read_text())
    assert doc["controller"]["rbf"]["basis"] == "imq"
    c = (out / "c" / "ara_controller.c").read_text()
    assert c.count("sqrtf(") == 21 and "expf(" not in c
    if shutil.which("gcc") is not None:
        script = (
            "import sys; from pathlib import Path; sys.path.append(sys.argv[1]);"
            "from test_export_c import step_check; from ara_jax.config import load_config;"
            "step_check(load_config(None, (), 'out/imq.json'), Path('cstep'), 2000); print('ok')"
        )
        (tmp_path / "cstep").mkdir()
        env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin", "HOME": str(Path.home())}
        env.update({k: v for k, v in os.environ.items() if k.startswith(("JAX_", "XLA_", "XDG_"))})
        res = subprocess.run([sys.executable, "-c", script, str(ROOT / "tests")], cwd=tmp_path,
                             env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
        assert res.returncode == 0 and "ok" in res.stdout, res.stderr[-3000:]
    # The kind is the configuration's choice: a misspelt one is named with the kinds there are.
    (tmp_path / "bad.toml").write_text('[controller.rbf]\nbasis = "imqq"\n')
    res = run(["validate", "bad.toml"], tmp_path)
    assert res.returncode == 2 and "'imq', got 'imqq'" in res.stderr, res.stderr
