"""Files a user gives and gets (issue 14, items 2, 3 and 9): output paths are checked before any
computation, every file-system problem is one line and exit 2, nothing of the user's is
replaced without --force, and files are created with the process umask."""

import json
import os
import stat
import subprocess
import sys

import pytest

from ara_jax.app.main import main
from ara_jax.io.files import MARKER, OutputError, atomic_write_text, prepare_out_dir

# One pytest-xdist worker runs this group: its tests share compiled programs in-process.
pytestmark = pytest.mark.xdist_group("cli")

# test_cli's short run: the same program, compiled once per process.
QUICK = ["--set", "sim.t_final=0.2", "--set", "sim.save_dt=0.01", "--set", "sim.settle_time=0.1"]
QUICK += ["--set", "sim.precision=float32"]


def one_error_line(capsys, *needles):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("ara-jax: error: ")
    for n in needles:
        assert n in err[0], err[0]
    return err[0]


@pytest.mark.check
def test_export_prints_without_out_and_refuses_to_overwrite(tmp_path, capsys):
    assert main(["export"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["controller"]["kind"] == "adaptive_rbf"
    assert not (tmp_path / "out").exists()

    target = tmp_path / "tuned.json"
    target.write_text("my gains\n")
    assert main(["export", "--out", str(target)]) == 2
    one_error_line(capsys, "--out", "exists", "--force")
    assert target.read_text() == "my gains\n"
    assert main(["export", "--out", str(target), "--force"]) == 0
    assert json.loads(target.read_text())["controller"]["kind"] == "adaptive_rbf"


CONFIG_PROBLEMS = [
    ("folder", "is a folder"),
    ("missing.toml", "no such file"),
]


@pytest.mark.check
@pytest.mark.parametrize("command", ["simulate", "sweep", "tune"])
@pytest.mark.parametrize("name,expect", CONFIG_PROBLEMS)
def test_unusable_config_path_is_one_line(tmp_path, capsys, command, name, expect):
    (tmp_path / "folder").mkdir()
    code = main([command, str(tmp_path / name), "--out", str(tmp_path / "o")])
    assert code == 2
    one_error_line(capsys, expect)


@pytest.mark.check
def test_unreadable_gains_is_one_line(tmp_path, capsys):
    (tmp_path / "g").mkdir()
    assert main(["simulate", *QUICK, "--gains", str(tmp_path / "g")]) == 2
    one_error_line(capsys, "--gains", "is a folder")


SWEEP = """
[sim]
t_final = 0.2
save_dt = 0.01
settle_time = 0.1
precision = "float32"
[sweep]
mode = "grid"
[sweep.axes]
"plant.payload_mass" = { start = 0.0, stop = 1.0, num = 2 }
"""

TUNE = """
[sim]
t_final = 0.05
save_dt = 0.01
settle_time = 0.02
precision = "float32"
[tune]
steps = 1
t_final = 0.05
params = ["controller.Kp"]
[tune.train]
mode = "random"
samples = 2
seed = 1
[tune.train.axes]
"plant.payload_mass" = { start = 0.0, stop = 2.0 }
[tune.validate]
mode = "random"
samples = 2
seed = 2
[tune.validate.axes]
"plant.payload_mass" = { start = 0.0, stop = 2.0 }
"""


def _argv(tmp_path, command):
    if command == "simulate":
        return ["simulate", *QUICK]
    p = tmp_path / f"{command}.toml"
    p.write_text(SWEEP if command == "sweep" else TUNE)
    return [command, str(p)]


@pytest.mark.check
@pytest.mark.parametrize("command", ["simulate", "sweep", "tune"])
def test_bad_out_is_refused_before_the_run(tmp_path, capsys, command):
    # The messages are prepare_out_dir's; a write failing after the run would read otherwise
    # ("a part of this path is a file", "File exists") and come after the progress lines.
    argv = _argv(tmp_path, command)
    a_file = tmp_path / "a_file"
    a_file.write_text("keep me\n")
    cases = [
        (a_file, "is a file, expected a folder"),  # --out names an existing file
        (a_file / "sub", "cannot create"),  # --out under a path that cannot be created
    ]
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "notes.txt").write_text("mine\n")
    cases.append((theirs, "did not write"))
    for out, expect in cases:
        assert main([*argv, "--out", str(out)]) == 2, out
        one_error_line(capsys, "--out", expect)
    assert a_file.read_text() == "keep me\n"
    assert sorted(os.listdir(theirs)) == ["notes.txt"]


def test_out_folder_reused_when_ours_and_with_force(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", *QUICK, "--out", str(out)]) == 0
    assert (out / MARKER).exists() and (out / "metrics.json").exists()
    assert main(["simulate", *QUICK, "--out", str(out)]) == 0  # ours: written again
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "notes.txt").write_text("mine\n")
    assert main(["simulate", *QUICK, "--out", str(theirs), "--force"]) == 0
    assert (theirs / "notes.txt").read_text() == "mine\n"
    assert (theirs / "metrics.json").exists()


@pytest.mark.check
def test_prepare_out_dir_accepts_folders_of_earlier_versions(tmp_path):
    old = tmp_path / "old_sweep"
    old.mkdir()
    (old / "manifest.json").write_text("{}")
    (old / "results.csv").write_text("x\n")
    assert prepare_out_dir(old) == old and (old / MARKER).exists()


@pytest.mark.check
def test_a_folder_marked_by_another_process_meanwhile_is_ours(tmp_path, monkeypatch):
    """The processes of a multi-process sweep prepare one --out at once: a process that looked
    for the marker just before another made it, and then at the folder, must not take the
    marker for a stranger's file (it did: test_sweeps' two-process run failed with "holds
    files that ara-jax did not write", one run in the CI's extended tier)."""
    import pathlib

    out = tmp_path / "mp"
    out.mkdir()
    (out / MARKER).touch()  # made by the other process
    real_exists = pathlib.Path.exists

    def exists(self, *a, **k):  # this process looked before the other made it
        return False if self.name == MARKER else real_exists(self, *a, **k)

    monkeypatch.setattr(pathlib.Path, "exists", exists)
    assert prepare_out_dir(out) == out
    monkeypatch.undo()
    (out / "notes.txt").write_text("mine")  # a stranger's file is still refused
    (out / MARKER).unlink()
    with pytest.raises(OutputError, match="did not write"):
        prepare_out_dir(out)


@pytest.mark.check
def test_files_are_created_with_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        p = atomic_write_text(tmp_path / "a.txt", "x")
        assert stat.S_IMODE(p.stat().st_mode) == 0o644
        os.umask(0o077)
        p = atomic_write_text(tmp_path / "b.txt", "x")
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
    finally:
        os.umask(old)
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]


@pytest.mark.check
def test_no_traceback_from_a_subprocess(tmp_path):
    """The installed entry point, as a shell sees it: exit 2, one line, no traceback."""
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    r = subprocess.run(
        [sys.executable, "-m", "ara_jax", "simulate", *QUICK, "--out", str(a_file)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "--out" in r.stderr


@pytest.mark.check
def test_help_shows_defaults_and_every_option(capsys):
    for command in ("simulate", "sweep", "tune", "export"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = capsys.readouterr().out
        for opt in ("--out", "--force", "--set", "--gains"):
            assert opt in text, (command, opt)
        if command != "export":
            assert "(default: out/" in text, command
    with pytest.raises(SystemExit):
        main(["tune", "--help"])
    assert "continue from the checkpoint" in capsys.readouterr().out


@pytest.mark.check
def test_input_that_changes_or_misses_the_config_is_said(tmp_path, capsys):
    # An RBF key given to a robust controller: an error naming it.
    argv = ["simulate", "--set", "controller.kind='robust'", "--set", "controller.rbf.width=3"]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, "controller.rbf.width", "only controller.kind = 'adaptive_rbf' reads")
    # So is a robust/adaptive-only key given to a PD controller, or Kd to the paper's controller.
    assert main(["simulate", "--set", "controller.Kd=5", "--out", str(tmp_path / "o")]) == 2
    one_error_line(capsys, "controller.Kd", "'pd' or 'computed_torque' or 'pid' reads it")
    # Gains of another kind: a notice, and the gains' kind is the one used.
    robust = tmp_path / "robust.json"
    assert main(["export", "--set", "controller.kind='robust'", "--out", str(robust)]) == 0
    capsys.readouterr()
    assert main(["export", "--gains", str(robust)]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["controller"]["kind"] == "robust"
    assert "ara-jax: notice: --gains: the gains are of controller.kind 'robust'" in cap.err
    # A config whose RBF table the chosen controller does not read: a notice.
    p = tmp_path / "c.toml"
    p.write_text('[controller]\nkind = "robust"\n[controller.rbf]\nwidth = 3.0\n')
    assert main(["export", str(p)]) == 0
    err = capsys.readouterr().err
    assert "notice: controller.rbf: unused, only controller.kind = 'adaptive_rbf'" in err
    assert err.count("notice") == 1  # the whole table is one notice, not one per key
    # Settings the chosen options leave unread, each a notice naming the key and the option.
    p.write_text(
        '[controller]\nkind = "adaptive_rbf"\nmodel_scale = 0.8\n'
        '[disturbance]\nsign = "exact"\nsign_width = 0.1\n'
        '[base]\nmotion = "fixed"\neuler_amplitude = [0.1, 0.1, 0.0]\n'
    )
    assert main(["export", str(p)]) == 0
    err = capsys.readouterr().err
    assert "notice: controller.model_scale: unused, only controller.kind = 'robust'" in err
    assert "notice: disturbance.sign_width: unused, only a smooth disturbance.sign" in err
    assert "notice: base.euler_amplitude: unused, only base.motion = 'hover' reads it" in err
    # Read by one value of a structural axis: no notice.
    p.write_text(
        '[controller]\nkind = "adaptive_rbf"\nmodel_scale = 0.8\n'
        '[sweep]\nmode = "grid"\n[sweep.axes]\n'
        '"controller.kind" = { values = ["adaptive_rbf", "robust"] }\n'
        '"plant.payload_mass" = { start = 0.0, stop = 1.0, num = 2 }\n'
    )
    assert main(["validate", str(p)]) == 0
    assert "notice" not in capsys.readouterr().err


def test_units_in_the_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", *QUICK, "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].split() == ["metric", "joint", "1", "joint", "2", "unit"]
    assert any(line.split()[0] == "rms_torque" and line.endswith("N m") for line in printed)
    units = json.loads((out / "metrics.json").read_text())["units"]
    assert units["rms_error_settled"] == "rad" and units["torque_variation"] == "N m/s"


@pytest.mark.check
def test_config_reference_is_current():
    """docs/config.md documents every key's default and unit; regenerate it with
    python experiments/config_reference.py when the schema changes."""
    from pathlib import Path

    from ara_jax.config.reference import reference_markdown
    from ara_jax.config.schema import SCHEMA

    text = (Path(__file__).resolve().parents[1] / "docs" / "config.md").read_text()
    assert text == reference_markdown()
    assert all(f"| `{k}` |" in text for k in SCHEMA)


@pytest.mark.check
def test_relative_links_resolve():
    """Every relative link of README.md and docs/ names a file of the repository."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for doc in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text()):
            if "://" in target:
                continue
            assert (doc.parent / target).exists(), (doc.name, target)
        assert "../shared" not in doc.read_text(), doc.name
