"""``ara-jax demo`` (``make demo``): the main job on the embedded defaults.

1. reproduces the paper's section 7 into ``out/`` (Figs. 5-10, summary.md);
2. runs the payload sweep, adaptive RBF against robust (``out/payload_sweep/``);
3. runs a short tuning study and writes ``out/tuned.json``.

The three are independent (each writes its own files), and most of a first demo is XLA compiling
their programs, one core a program: so the second and third run in processes of their own beside
the first (:func:`demo`'s ``parallel``), sharing the compilation cache, and what they print is
shown in order, each section after the one before. Their results are the same bits as in one
process.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ..io.files import mark_out_dir
from .payload import payload_study
from .reproduce import reproduce

__all__ = ["demo", "SECTIONS"]


def _reproduce(out: Path, configs: Path, progress) -> None:
    reproduce(out, configs, progress=progress)


def _payload(out: Path, configs: Path, progress) -> None:
    payload_study(out / "payload_sweep", configs.parent / "payload_sweep.toml", progress=progress)


def _tuning(out: Path, configs: Path, progress) -> None:
    short_tuning(out, configs.parent / "tune_paper.toml", progress=progress)


#: The demo's sections in order: ``(heading, function(out, configs, progress))``.
SECTIONS = (
    ("== 1. reproduction of the paper's section 7 ==", _reproduce),
    ("== 2. payload sweep: adaptive RBF against robust ==", _payload),
    ("== 3. a short tuning run (experiments/tune_paper.toml, shortened) ==", _tuning),
)


def demo(
    out: Path, configs: Path, progress=print, parallel: bool = True, sections=SECTIONS
) -> None:
    """Run ``sections`` (``(heading, function(out, configs, progress))``, :data:`SECTIONS` by
    default) into ``out``. With ``parallel`` the first runs here and the others each in a
    process of its own, all started at once (:func:`_start`; a section's function is sent by
    name, so it must be a module's); their lines (``progress``'s and whatever they print) come
    back in order, a section's after the one before it has ended. An error in one (a bad
    config's lines) is raised here as it was there.

    Measured on the 2-core machine (``benchmarks/first_result.py``, docs/development.md): cold
    (an empty compilation cache) 44 s side by side (the median of two A/B sittings), warm
    27 s."""
    out = mark_out_dir(out)
    (heading, first), rest = sections[0], sections[1:]
    children = [_start(fn, out, configs) for _, fn in rest] if parallel else []
    try:
        progress(heading)
        first(out, configs, progress)
        for i, (heading, section) in enumerate(rest):
            progress(heading)
            if parallel:
                _replay(children[i], progress)
            else:
                section(out, configs, progress)
    finally:
        for child in children:
            _stop(child)


# --------------------------------------------------------------------------- the processes
def _start(section, out: Path, configs: Path):
    """``section(out, configs, progress)`` in a new process (``spawn``: a fresh interpreter,
    never a fork of one whose JAX runtime has threads). It inherits the environment this
    process set up (``XLA_FLAGS``, the compilation cache's folder), sends its lines back on a
    queue, and ends when this process does."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(
        target=_child, args=(section, str(out), str(configs), queue), name=section.__name__
    )
    proc.start()
    return proc, queue


def _replay(child, progress) -> None:
    """Show a section's lines as they come, until it ends; its error raised here."""
    import queue as queues

    from .._errors import ConfigError

    proc, queue = child
    while True:
        try:
            kind, value = queue.get(timeout=1.0)
        except queues.Empty:
            if proc.is_alive():
                continue
            raise RuntimeError(
                f"demo section {proc.name} ended without a word (exit status {proc.exitcode})"
            ) from None
        if kind == "line":
            progress(value)
        elif kind in ("out", "err"):
            stream = sys.stdout if kind == "out" else sys.stderr
            stream.write(value)
            stream.flush()
        elif kind == "done":
            proc.join()
            return
        elif kind == "problems":
            raise ConfigError(value)
        elif kind == "interrupted":
            raise KeyboardInterrupt
        else:  # "crash": a bug, with the child's traceback
            raise RuntimeError(f"demo section {proc.name} failed:\n{value}")


def _stop(child) -> None:
    """End a section's process if it still runs (this one stopping early): Ctrl-C first, so
    that it ends as the command would, then the signal that cannot be refused."""
    import signal

    proc, _ = child
    if proc.is_alive():
        try:
            os.kill(proc.pid, signal.SIGINT)
        except OSError:
            pass
        proc.join(5)
    if proc.is_alive():
        proc.kill()
        proc.join()


class _ToQueue:
    """A text stream whose writes go to the parent's queue as ``(kind, text)``."""

    def __init__(self, queue, kind: str):
        self.queue, self.kind = queue, kind

    def write(self, text: str) -> int:
        if text:
            self.queue.put((self.kind, text))
        return len(text)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


def _child(section, out: str, configs: str, queue) -> None:
    """A section's process: the command's set-up (Ctrl-C, the cache, 64-bit mode), then the
    section, its lines to ``queue``; it ends with one message saying how."""
    import signal
    import traceback
    import warnings

    from .._errors import AraError, AraNotice
    from ._interrupt import Interrupts

    interrupts = Interrupts(say=lambda s: None)  # the parent says the line
    interrupts.install()
    _die_with_parent(signal.SIGINT)
    sys.stdout, sys.stderr = _ToQueue(queue, "out"), _ToQueue(queue, "err")
    try:
        from .._x64 import ensure_x64
        from ._cache import configure_cache
        from ._notice import show_notice

        configure_cache(os.environ)
        ensure_x64()
        with warnings.catch_warnings():
            warnings.simplefilter("always", AraNotice)
            warnings.showwarning = show_notice
            section(Path(out), Path(configs), lambda s: queue.put(("line", s)))
        queue.put(("done", None))
    except KeyboardInterrupt:  # the parent may be gone: do not wait for it to read
        queue.put(("interrupted", None))
        queue.cancel_join_thread()
        interrupts.exit_now()
    except AraError as e:
        queue.put(("problems", getattr(e, "problems", None) or [str(e)]))
    except BaseException:
        queue.put(("crash", traceback.format_exc()))
    queue.close()
    queue.join_thread()
    os._exit(0)  # no interpreter shutdown while XLA's threads may still work


def _die_with_parent(sig) -> None:
    """Ask Linux to send ``sig`` to this process when its parent ends (``PR_SET_PDEATHSIG``), so
    that a section never outlives the command; elsewhere nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(sig))  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


#: The demo's tuning run: the shipped study, cut to a few steps and fewer scenarios so that it
#: takes about a minute; ``ara-jax tune experiments/tune_paper.toml`` runs it in full.
SHORT_TUNING = [
    "tune.steps=6",
    "tune.train.samples=8",
    "tune.validate.samples=3",
    "tune.t_final=2.0",
    "tune.checkpoint_every=3",
]


def short_tuning(out: Path, config: Path, progress=print) -> None:
    import shutil

    from ..config.load import load_raw
    from ..config.schema import resolve
    from ..config.tune import parse_tune
    from ..io.files import atomic_write_bytes
    from .tune import tune

    raw = load_raw(config, SHORT_TUNING)
    spec = parse_tune(raw, resolve(raw))
    tdir = out / "tuning"
    if tdir.exists():
        shutil.rmtree(tdir)  # a demo starts afresh; ara-jax tune --resume continues a study
    res = tune(raw, spec, tdir, progress=progress)
    atomic_write_bytes(out / "tuned.json", (tdir / "tuned.json").read_bytes())
    m = res.gains["metrics"]
    if res.gains.get("envelope"):  # where the gains hold against the paper's
        from .envelope import envelope_table

        for line in envelope_table(res.gains["envelope"]):
            progress(line)
    progress(
        "validation settled RMS error (mean over scenarios and joints): "
        f"paper settings {m['before']['validate']['rms_error_settled_mean']:.5f} rad, "
        f"tuned {m['after']['validate']['rms_error_settled_mean']:.5f} rad; "
        f"gains in {out}/tuned.json"
    )
