"""The command's kept programs (ara_jax/app/_programs.py): a kept program gives the run's bits,
a new process's cache finds it, anything else in the key or a damaged file traces afresh."""

import numpy as np
import pytest

from ara_jax.app._programs import ProgramCache
from ara_jax.app.run import config_jsonable, run
from ara_jax.config import load_config

pytest.importorskip("flatbuffers")

SHORT = ["sim.t_final=0.2", "sim.settle_time=0.1", "sim.save_dt=0.01", "sim.precision='float32'"]


def _same(a, b):
    for k in a.metrics:
        if k != "wall_s":
            np.testing.assert_array_equal(np.asarray(a.metrics[k]), np.asarray(b.metrics[k]))
    for k in a.trajectory:
        np.testing.assert_array_equal(a.trajectory[k], b.trajectory[k])


def test_a_kept_program_runs_the_same_bits_and_is_found_again(tmp_path):
    cfg = load_config(None, SHORT)
    plain = run(cfg)
    first = ProgramCache(tmp_path)
    _same(plain, run(cfg, programs=first))
    assert (first.hits, first.misses) == (0, 2)  # the loop and the feasibility check
    assert len(list(tmp_path.glob("*.jaxexport"))) == 2
    again = ProgramCache(tmp_path)  # a new process's cache on the same folder
    _same(plain, run(cfg, programs=again))
    assert (again.hits, again.misses) == (2, 0)
    other = load_config(None, [*SHORT, "controller.Kp=[30.0, 30.0]"])
    third = ProgramCache(tmp_path)
    res = run(other, programs=third)  # another config: its own key, traced and kept
    assert third.misses == 2 and res.metrics["rms_error"] != plain.metrics["rms_error"]
    _same(run(other), res)


def test_the_key_names_what_decides_the_program_and_a_damaged_file_is_traced(tmp_path):
    cache = ProgramCache(tmp_path)
    cfg = config_jsonable(load_config(None, SHORT))
    leaves = [np.zeros((2,), np.float32)]
    k = cache.key("simulate", cfg, ("s", True), leaves)
    assert k == cache.key("simulate", dict(cfg), ("s", True), leaves)
    assert k != cache.key("simulate", cfg, ("s", False), leaves)  # a static argument
    assert k != cache.key("simulate", cfg, ("s", True), [np.zeros((2,), np.float64)])  # dtype
    assert k != cache.key("feasibility", cfg, ("s", True), leaves)
    assert k != cache.key("simulate", {**cfg, "plant.payload_mass": 1.5}, ("s", True), leaves)
    full = load_config(None, SHORT)
    run(full, programs=cache)
    for f in tmp_path.glob("*.jaxexport"):
        f.write_bytes(b"not a program")
    damaged = ProgramCache(tmp_path)
    _same(run(full), run(full, programs=damaged))  # traced again, the same result
    assert damaged.misses == 2
    mended = ProgramCache(tmp_path)  # and kept again in place of the damaged files
    run(full, programs=mended)
    assert mended.hits == 2


def test_the_folder_keeps_the_programs_used_last_within_its_cap(tmp_path):
    import os

    cache = ProgramCache(tmp_path)
    for i in range(6):
        f = tmp_path / f"{i}.jaxexport"
        f.write_bytes(b"x" * 1000)
        os.utime(f, (1000 + i, 1000 + i))
    (tmp_path / "other.txt").write_bytes(b"y" * 5000)  # not a program: left alone
    cache.prune(max_bytes=2500)
    assert sorted(f.name for f in tmp_path.iterdir()) == ["4.jaxexport", "5.jaxexport", "other.txt"]
