"""The XLA options the ``ara-jax`` command starts its process with.

- ``xla_cpu_small_while_loop_byte_threshold``: XLA's CPU runtime runs each kernel of a loop body
  as a separate task and pays a scheduling cost for each (a fraction of a microsecond) at every
  time step; one step of a group of 128 trajectories is a few hundred kernels. With the
  threshold raised, XLA compiles each such loop into one function and runs it without that
  cost: the sweep's group program ran 1.5x faster at the default precision.
- ``xla_cpu_prefer_vector_width=512`` where the CPU has AVX-512 (XLA prefers 256-bit vectors
  by default): a further 1.2x on the CI machine type's Intel Xeon; both together on today's
  code, 1.6x.

Both are measured in docs/benchmarks.md (``python benchmarks/ladder.py``).

- ``xla_cpu_use_multi_output_fusion`` instead of the small-loop option where the command runs
  the whole free-flying robot (a base kind whose ``scalar_step`` is set, or a ``base.preset``):
  its step is
  written on scalars (``model/floating_scalar.py``), and XLA's default fusion copies each
  cheap shared value into every consumer (the step 6x slower); with this option XLA fuses
  without copying, into loops with several outputs. The closed loop ran 3.5x faster than
  the array step under the small-loop option (docs/free_flight.md §8), but the
  prescribed-base sweep 0.7x (4.1e6 against 5.9e6 trajectory-steps/s, one thread, this
  machine): so each program gets its own. The small-loop option with it made the free loop
  slower (one LLVM function for the whole step: 4.2e5 against 7.8e5, compile 28 s against
  13 s), so the two are not combined.

- The small-loop option only where the programs run long enough to pay for it: compiling a
  closed loop into one function costs compile time (a short tuning run, 6 CMA-ES generations
  of 8 x 8 scenarios, compiled for 118 s with it and 54 s without, and took 150 s against 93 s
  cold, the tuned gains the same to the printed digit; ``ara-jax simulate`` of case 7.2 23 s
  against 18 s cold, 2-core AMD EPYC). A sweep gets it; a tuning run when its work
  (generations x population x training scenarios x horizon steps, :func:`tune_work`) is at
  least :data:`LONG_TUNE_WORK` trajectory-steps; every other command (a simulation, an
  export, identify, the demo) compiles more than it runs and gets XLA's default.

They are process-wide options that XLA reads once, from ``XLA_FLAGS``, when JAX starts its CPU
backend (a per-program ``compiler_options`` refuses the backend's extra options, the small-loop
and the multi-output ones: "not a valid message value", and did not change the code for the
vector width), so the command sets them for its own process at start-up, before any array
exists. The library leaves the process alone: a script that imports ara_jax sets
``XLA_FLAGS`` itself (:func:`with_fast_loops` gives the value).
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
MULTI_OUTPUT_OPTION = "xla_cpu_use_multi_output_fusion"
MULTI_OUTPUT_FLAG = f"--xla_backend_extra_options={MULTI_OUTPUT_OPTION}"


def has_avx512(cpuinfo: str | None = None) -> bool:
    """Whether the CPU has AVX-512F (Linux's /proc/cpuinfo; False where it cannot be read)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return False
    return any(line.startswith("flags") and " avx512f" in line for line in cpuinfo.splitlines())


def with_fast_loops(
    xla_flags: str, avx512: bool | None = None, free_base: bool = False, small_loops: bool = True
) -> str:
    """``XLA_FLAGS`` with the command's options added; an option the flags already set (the
    user's choice, e.g. ``--xla_backend_extra_options=...=0`` to run without it) is left as
    it is. ``free_base``: the options of the whole free-flying robot's programs (multi-output
    fusion instead of the small-loop option); ``small_loops``: whether the arm's programs get
    the small-loop option (:func:`wants_small_loops`)."""
    if avx512 is None:
        avx512 = has_avx512()
    add = []
    if "xla_backend_extra_options" not in xla_flags and (free_base or small_loops):
        add.append(MULTI_OUTPUT_FLAG if free_base else SMALL_LOOP_FLAG)
    if avx512 and "xla_cpu_prefer_vector_width" not in xla_flags:
        add.append(VECTOR_WIDTH_FLAG)
    return " ".join([xla_flags.strip(), *add]).strip()


def runs_free_base(argv) -> bool:
    """Whether a command line names a configuration whose base kind steps on scalars (the
    whole free-flying robot, :attr:`~ara_jax.model.base.AbstractBaseParams.scalar_step`): a
    TOML file among its arguments whose ``base.motion``, after its ``base.preset`` if any, is
    such a kind. Read with the standard library and the configuration's own preset rule
    (no array is made: JAX must not start its backend before the options are set). A file that
    does not parse is left to the command, which reports it."""
    import tomllib

    from ..config.presets import apply_preset
    from ..model.base import BASE_KINDS

    for arg in argv:
        if not arg.endswith(".toml"):
            continue
        try:
            raw = apply_preset(tomllib.loads(Path(arg).read_text()))
        except (OSError, ValueError, UnicodeDecodeError):
            continue
        base = raw.get("base", {})
        motion = base.get("motion", BASE_KINDS.default) if isinstance(base, dict) else None
        kind = BASE_KINDS.get(motion) if isinstance(motion, str) else None
        if kind is not None and kind.scalar_step:
            return True
    return False


#: The tuning work (trajectory-steps) from which a tuning run gets the small-loop option. The
#: short run above (7.7e6) ran 39 s besides compiling without it and 32 s with it, against a
#: minute more of compiling: the option pays from about 7e7.
LONG_TUNE_WORK = 1e8
#: A gradient step's cost in trajectory-steps of the loss (the tangents or the adjoint pass).
GRADIENT_COST = 4.0


def _count(axes_table) -> int:
    """The scenarios of a sweep-like table (``[tune.train]``): its samples, or its grid's size."""
    if not isinstance(axes_table, dict):
        return 1
    if axes_table.get("mode") == "random":
        n = axes_table.get("samples", 1)
        return n if isinstance(n, int) else 1
    size = 1
    for ax in (axes_table.get("axes") or {}).values():
        if isinstance(ax, dict):
            v = ax.get("values")
            n = len(v) if isinstance(v, list) else ax.get("num", 1)
            size *= n if isinstance(n, int) and n > 0 else 1
    return size


def tune_work(raw: dict) -> float:
    """A tuning configuration's work in trajectory-steps: generations (``tune.steps``) x the
    population (CMA-ES; a gradient step :data:`GRADIENT_COST`) x the training scenarios x the
    training horizon's steps (``tune.t_final / sim.dt``), the missing keys at their defaults.
    An estimate for choosing options only."""
    import dataclasses

    from ..config.tune_spec import TuneSpec

    t = raw.get("tune") if isinstance(raw.get("tune"), dict) else {}
    sim = raw.get("sim") if isinstance(raw.get("sim"), dict) else {}
    d = {f.name: f.default for f in dataclasses.fields(TuneSpec)}
    num = lambda x, default: x if isinstance(x, int | float) and x > 0 else default  # noqa: E731
    cmaes = t.get("method", d["method"]) == "cmaes"
    pop = num(t.get("population"), d["population"]) if cmaes else GRADIENT_COST
    horizon = num(t.get("t_final"), d["t_final"]) / num(sim.get("dt"), 2e-4)
    return float(num(t.get("steps"), d["steps"]) * pop * _count(t.get("train")) * horizon)


def wants_small_loops(argv) -> bool:
    """Whether a command line's arm programs run long enough for the small-loop option (see
    above): ``sweep`` always; ``tune`` when the first configuration it names that parses has
    :func:`tune_work` of at least :data:`LONG_TUNE_WORK`; no other command."""
    import tomllib

    command = next((a for a in argv if not a.startswith("-")), None)
    if command == "sweep":
        return True
    if command != "tune":
        return False
    for arg in argv:
        if arg.endswith(".toml"):
            try:
                raw = tomllib.loads(Path(arg).read_text())
            except (OSError, ValueError, UnicodeDecodeError):
                continue
            return tune_work(raw) >= LONG_TUNE_WORK
    return False


def configure_process(environ, free_base: bool = False, small_loops: bool = True) -> bool:
    """Add the options to ``environ["XLA_FLAGS"]`` if JAX has not started a backend yet (XLA
    would not read them later); ``free_base`` and ``small_loops`` as :func:`with_fast_loops`.
    Returns whether the process runs with the small-loop option (a threshold above 0)."""
    from jax._src import xla_bridge

    flags = environ.get("XLA_FLAGS", "")
    if not xla_bridge.backends_are_initialized():
        environ["XLA_FLAGS"] = flags = with_fast_loops(
            flags, free_base=free_base, small_loops=small_loops
        )
    m = re.search(SMALL_LOOP_OPTION + r"=(\d+)", flags)
    return m is not None and int(m.group(1)) > 0
