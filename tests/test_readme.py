"""The README's tour runs as written: every ``ara-jax`` command of its shell blocks, in order, in
a fresh folder beside the checkout's experiments/, exits 0 and writes the files the README says
it writes."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import command_environment

ROOT = Path(__file__).resolve().parents[1]

#: What each command of the tour writes, by its ``--out``: each name is checked in the README's
#: text too, so that the README and this list say the same.
WRITES = {
    "out/tour/paper": ["metrics.json", "trajectory.csv", "config.json", "states.png",
                       "errors.png", "torques.png", "estimates.png"],
    "out/tour/sweep": ["results.csv", "manifest.json",
                       "rms_error_settled_1_vs_plant.payload_mass.png"],
    "out/tour/tune": ["tuned.json", "history.csv", "tuning.png"],
    "out/tour/tuned": ["metrics.json", "trajectory.csv"],
    "out/tour/paper_7_1.json": [""],
    "out/tour/c": ["ara_controller.h", "ara_controller.c"],
}  # fmt: skip


def tour() -> str:
    text = (ROOT / "README.md").read_text()
    start, end = text.index("--8<-- [start:tour]"), text.index("--8<-- [end:tour]")
    return text[start:end]


def tour_commands(text: str) -> list[list[str]]:
    blocks = re.findall(r"```sh\n(.*?)```", text, flags=re.S)
    lines = [ln.split("#")[0].strip() for b in blocks for ln in b.splitlines()]
    return [shlex.split(ln)[1:] for ln in lines if ln.startswith("ara-jax ")]


def test_the_tour_parses_into_the_commands_it_shows():
    cmds = tour_commands(tour())
    assert [c[0] for c in cmds] == ["simulate", "sweep", "tune", "simulate", "export", "export-c"]
    outs = [c[c.index("--out") + 1] for c in cmds]
    assert sorted(outs) == sorted(WRITES)
    text = tour()
    for files in WRITES.values():
        for name in files:
            assert name.split("_vs_")[0] in text, name


@pytest.mark.extended
@pytest.mark.long
def test_every_command_of_the_tour_runs_and_writes_what_it_says(tmp_path):
    (tmp_path / "experiments").symlink_to(ROOT / "experiments")
    # As a user runs them (the command's XLA options and compile level, its choice of what the
    # cache keeps), in the suite's cache folder: unoptimised, the sweep and the tuning run took
    # 43 and 90 s where the command takes 9 and 24 s with its programs cached.
    env = command_environment()
    env.pop("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", None)
    for args in tour_commands(tour()):
        t0 = time.perf_counter()
        res = subprocess.run(
            [sys.executable, "-m", "ara_jax", *args], cwd=tmp_path, capture_output=True,
            text=True, timeout=600, env=env,
        )  # fmt: skip
        print(args[0], f"{time.perf_counter() - t0:.1f} s")
        assert res.returncode == 0, (args, res.stderr[-3000:])
        assert "Traceback" not in res.stderr, (args, res.stderr[-3000:])
        out = tmp_path / args[args.index("--out") + 1]
        for name in WRITES[args[args.index("--out") + 1]]:
            assert (out / name).is_file(), (args, name)
    # What the README says of the results, as far as they carry across CPUs.
    paper = json.loads((tmp_path / "out/tour/paper/metrics.json").read_text())
    assert paper["rms_error_settled"] == pytest.approx([0.0126, 0.00499], rel=5e-3)
    tuned = json.loads((tmp_path / "out/tour/tuned/metrics.json").read_text())
    assert max(tuned["rms_error_settled"]) < 0.5 * max(paper["rms_error_settled"])
    header = (tmp_path / "out/tour/c/ara_controller.h").read_text()
    assert "void ara_step(" in header  # the step the README says it exports
