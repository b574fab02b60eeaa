"""Sections for tests/test_demo.py's runs of :func:`ara_jax.app.demo.demo`: module-level
functions, because a section runs in a process of its own and is sent there by name."""

import os
import sys
import time

from ara_jax._errors import ConfigError


def _mark(out, name):
    (out / f"{name}.pid").write_text(str(os.getpid()))
    (out / f"{name}.start").write_text(repr(time.time()))


def waits_for_the_last(out, configs, progress):
    """Ends once the last section has started (60 s at most): only sections run at once can."""
    _mark(out, "a")
    progress("a1")
    deadline = time.time() + 60.0
    while not (out / "c.start").exists() and time.time() < deadline:
        time.sleep(0.05)
    (out / "a.end").write_text(repr(time.time()))


def here(out, configs, progress):
    _mark(out, "a")
    progress("a1")


def prints(out, configs, progress):
    _mark(out, "b")
    progress("b1")
    print("printed")
    print("to stderr", file=sys.stderr)
    progress("b2")


def quiet(out, configs, progress):
    _mark(out, "c")
    progress("c1")


def bad_input(out, configs, progress):
    progress("c1")
    raise ConfigError("tune.steps: expected an integer >= 1, got 0")


GOOD = (("== a", waits_for_the_last), ("== b", prints), ("== c", quiet))
SERIAL = (("== a", here), ("== b", prints), ("== c", quiet))
BAD = (("== a", here), ("== b", prints), ("== c", bad_input))
