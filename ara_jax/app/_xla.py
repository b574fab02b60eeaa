"""The XLA options the ``ara-jax`` command starts its process with.

- ``xla_cpu_small_while_loop_byte_threshold``: XLA's CPU runtime runs each kernel of a loop body
  as a separate task and pays a scheduling cost for each (a fraction of a microsecond) at every
  time step; one step of a group of 128 trajectories is a few hundred kernels. With the
  threshold raised, XLA compiles each such loop into one function and runs it without that
  cost: the sweep's group program ran 1.5x faster at the default precision.
- ``xla_cpu_prefer_vector_width=512`` where the CPU has AVX-512 (XLA prefers 256-bit vectors
  by default): a further 1.2x on the CI machine type's Intel Xeon; both together on today's
  code, 1.6x.

Both are measured in docs/benchmarks.md (``python benchmarks/ladder.py``). They are
process-wide options that XLA reads once, from ``XLA_FLAGS``, when JAX starts its CPU backend (a
per-program ``compiler_options`` refuses the first and did not change the code for the second),
so the command sets them for its own process at start-up, before any array exists. The library
leaves the process alone: a script that imports ara_jax sets ``XLA_FLAGS`` itself
(:func:`with_fast_loops` gives the value).
"""

from __future__ import annotations

import re
from pathlib import Path

SMALL_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"
#: Above any loop of this project (the outer loop over a chunk's groups included): every loop
#: without a call XLA must leave to its runtime becomes one function.
SMALL_LOOP_BYTES = 100_000_000
SMALL_LOOP_FLAG = f"--xla_backend_extra_options={SMALL_LOOP_OPTION}={SMALL_LOOP_BYTES}"
VECTOR_WIDTH_FLAG = "--xla_cpu_prefer_vector_width=512"


def has_avx512(cpuinfo: str | None = None) -> bool:
    """Whether the CPU has AVX-512F (Linux's /proc/cpuinfo; False where it cannot be read)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return False
    return any(line.startswith("flags") and " avx512f" in line for line in cpuinfo.splitlines())


def with_fast_loops(xla_flags: str, avx512: bool | None = None) -> str:
    """``XLA_FLAGS`` with the command's options added; an option the flags already set (the
    user's choice, e.g. ``--xla_backend_extra_options=...=0`` to run without it) is left as
    it is."""
    if avx512 is None:
        avx512 = has_avx512()
    add = []
    if "xla_backend_extra_options" not in xla_flags:
        add.append(SMALL_LOOP_FLAG)
    if avx512 and "xla_cpu_prefer_vector_width" not in xla_flags:
        add.append(VECTOR_WIDTH_FLAG)
    return " ".join([xla_flags.strip(), *add]).strip()


def configure_process(environ) -> bool:
    """Add the options to ``environ["XLA_FLAGS"]`` if JAX has not started a backend yet (XLA
    would not read them later). Returns whether the process runs with the small-loop option
    (a threshold above 0)."""
    from jax._src import xla_bridge

    flags = environ.get("XLA_FLAGS", "")
    if not xla_bridge.backends_are_initialized():
        environ["XLA_FLAGS"] = flags = with_fast_loops(flags)
    m = re.search(SMALL_LOOP_OPTION + r"=(\d+)", flags)
    return m is not None and int(m.group(1)) > 0
