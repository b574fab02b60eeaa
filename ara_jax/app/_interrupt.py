"""Ctrl-C for the ``ara-jax`` command: exit status 130 at any moment, never a crash, nothing
finished lost.

Three things stood in the way with Python's own handling of SIGINT (measured on the 2-core
machine type, a sweep interrupted while XLA compiled its program):

- Python runs a signal's handler in the main thread, between two bytecodes. While the main
  thread is inside a long C++ call (XLA compiling a program: 10-30 s) nothing happens, and the
  ``KeyboardInterrupt`` came 14-25 s after the key.
- After it, the interpreter's shutdown ran while XLA's own threads still worked: a segmentation
  fault (exit 139) in 2 of 3 tries, after "interrupted; finished files are kept".
- Raised inside a garbage-collector callback (JAX registers one, ``_xla_gc_callback``) the
  exception is printed as "Exception ignored" and dropped: the run went on to the end, exit 0.

What :class:`Interrupts` does instead, once :meth:`Interrupts.install` ran in the command's
process (the library never installs it: importing ara_jax changes no process-wide setting):

- The handler raises ``KeyboardInterrupt`` as Python's does, so the command's ``except`` paths
  (the tuner's checkpoint of the steps finished since the last one) run where they can. Caught
  inside a frame that drops exceptions (a gc callback, a ``__del__``), it raises nothing there
  and interrupts the main thread again 50 ms later, outside it.
- ``signal.set_wakeup_fd`` makes the C-level handler write a byte to a pipe the moment the
  signal arrives, whatever the main thread does; a watcher thread reads it. If the process has
  not ended ``grace_s`` after the key (the main thread stuck in XLA), or at a second Ctrl-C, the
  watcher runs the registered keeper (:meth:`keep`: the tuner registers one that writes its
  checkpoint of the last finished step), says the one line and ends the process with
  ``os._exit(130)``, which runs no interpreter shutdown.
- :func:`exit_now` ends the main thread's own path the same way (no shutdown: no crash).

Every output file is written to a temporary name and renamed (``io/files.py``), so an exit at any
moment leaves each file whole, old or new.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

__all__ = ["Interrupts", "MESSAGE", "EXIT_INTERRUPTED"]

EXIT_INTERRUPTED = 130
MESSAGE = "ara-jax: interrupted; finished files are kept"


def _drops_exceptions(frame) -> bool:
    """Whether ``frame`` or a caller is a gc callback or a ``__del__``, where Python prints an
    exception and drops it."""
    codes = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        if frame.f_code in codes or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


class Interrupts:
    """SIGINT handling for one command process (see the module's text).

    ``grace_s``: how long after the key the main thread has to end on its own; ``say``: where
    the closing line goes (stderr)."""

    def __init__(self, grace_s: float = 1.0, say: Callable[[str], None] | None = None):
        self.grace_s = grace_s
        self._say = say or (lambda s: print(s, file=sys.stderr, flush=True))
        self._lock = threading.Lock()
        self._said = False
        self._keeper: Callable[[], str | None] | None = None
        self._keys = 0

    # ------------------------------------------------------------------ the command's side
    def install(self) -> None:
        """Take SIGINT for this process (main thread only)."""
        r, w = os.pipe()
        os.set_blocking(w, False)
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        signal.signal(signal.SIGINT, self._handler)
        threading.Thread(target=self._watch, args=(r,), name="ara-jax-ctrl-c", daemon=True).start()

    def keep(self, keeper: Callable[[], str | None] | None) -> None:
        """Register the function that writes what is finished but only in memory (or None: no
        longer any); it returns a line to say, or None. The watcher calls it before it ends a
        process whose main thread did not come back in time."""
        self._keeper = keeper

    def say_once(self) -> None:
        """The closing line, once per process, whichever path gets there first."""
        with self._lock:
            if not self._said:
                self._said = True
                self._say(MESSAGE)

    def exit_now(self) -> None:
        """End the process with status 130 after the closing line, without the interpreter's
        shutdown (XLA's threads may still be working)."""
        self.say_once()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(EXIT_INTERRUPTED)

    # ------------------------------------------------------------------ the signal's side
    def _handler(self, signum, frame) -> None:
        if _drops_exceptions(frame):
            threading.Timer(0.05, self._interrupt_main).start()
            return
        raise KeyboardInterrupt

    def _interrupt_main(self) -> None:
        import _thread

        _thread.interrupt_main(signal.SIGINT)  # runs the handler again, in the main thread

    def _watch(self, fd: int) -> None:
        deadline = None
        while True:
            timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
            if _readable(fd, timeout):
                data = os.read(fd, 64)
                self._keys += data.count(signal.SIGINT.value)
                if self._keys >= 2:
                    return self._give_up()
                if deadline is None and self._keys:
                    deadline = time.monotonic() + self.grace_s
            elif deadline is not None:
                return self._give_up()

    def _give_up(self) -> None:
        keeper = self._keeper
        if keeper is not None:
            try:
                line = keeper()
            except Exception as e:  # the exit goes on: the last checkpoint stays as it was
                line = f"ara-jax: could not write the checkpoint at the interrupt: {e}"
            if line:
                self._say(line)
        self.exit_now()


def _readable(fd: int, timeout: float | None) -> bool:
    import select

    return bool(select.select([fd], [], [], timeout)[0])
