"""``ara-jax demo``'s sections run side by side, each but the first in a process of its own,
and show their lines in order (app/demo.py)."""

import os

import demo_sections
import pytest

from ara_jax._errors import ConfigError
from ara_jax.app.demo import SECTIONS, demo


def test_the_sections_run_beside_each_other_and_show_in_order(tmp_path, capsys):
    out, lines = tmp_path / "out", []
    demo(out, tmp_path, progress=lines.append, sections=demo_sections.GOOD)
    # Each section's lines after the one before it ended, though the first ended last.
    assert lines == ["== a", "a1", "== b", "b1", "b2", "== c", "c1"]
    printed = capsys.readouterr()
    assert printed.out == "printed\n" and printed.err == "to stderr\n"
    pids = {(out / f"{n}.pid").read_text() for n in "abc"}
    assert len(pids) == 3 and str(os.getpid()) == (out / "a.pid").read_text()
    # ... and they ran at once: the last section started before the first one ended.
    assert float((out / "c.start").read_text()) < float((out / "a.end").read_text())


def test_in_one_process_the_same_lines(tmp_path, capsys):
    out, lines = tmp_path / "out", []
    demo(out, tmp_path, progress=lines.append, parallel=False, sections=demo_sections.SERIAL)
    assert lines == ["== a", "a1", "== b", "b1", "b2", "== c", "c1"]
    assert capsys.readouterr().out == "printed\n"
    assert len({(out / f"{n}.pid").read_text() for n in "abc"}) == 1


def test_a_sections_bad_input_is_the_commands_one_line(tmp_path):
    lines = []
    with pytest.raises(ConfigError) as e:
        demo(tmp_path / "out", tmp_path, progress=lines.append, sections=demo_sections.BAD)
    assert e.value.problems == ["tune.steps: expected an integer >= 1, got 0"]
    assert lines[-2:] == ["== c", "c1"]


def test_the_shipped_sections_are_module_functions():
    """A section is sent to its process by name: each must be a module's own function."""
    import importlib

    for _, fn in SECTIONS:
        assert getattr(importlib.import_module(fn.__module__), fn.__name__) is fn
