"""Where a cold ``ara-jax simulate`` spends its compile: trace, XLA compile and run of one program.

    python benchmarks/compile_time.py [--set KEY=VALUE ...] [--xla-flags FLAGS] [--no-trajectory]

Builds the config (the defaults, case 7.2, with the ``--set`` overrides, TOML values as on the
command line), then lowers, compiles and runs ``simulate`` of it as the command does, with the
persistent compilation cache off (every run a cold compile). ``--xla-flags``: ``XLA_FLAGS`` for
this process instead of the command's own options (``app/_xla.py``). Prints the wall seconds
of each phase, the process's CPU seconds of the compile, and ``rms_error_settled`` (so that a
change of the options that changes the arithmetic shows). One program a process: run it once
per variant, interleaved, and compare within one sitting (the compile time of one program
varied by 20-30% between runs on the 2-core machine).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", action="append", default=[], help="KEY=VALUE, as the command's")
    p.add_argument("--xla-flags", default=None, help="XLA_FLAGS instead of the command's")
    p.add_argument("--no-trajectory", action="store_true", help="save no trajectory")
    args = p.parse_args(argv)

    from ara_jax.app._xla import with_fast_loops

    flags = with_fast_loops("") if args.xla_flags is None else args.xla_flags
    os.environ["XLA_FLAGS"] = flags
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)  # as the command (its float32 programs the same)
    jax.config.update("jax_enable_compilation_cache", False)
    from machine import cpu_model

    from ara_jax.app.run import _SIMULATE  # the command's program
    from ara_jax.config.build import build_scenario
    from ara_jax.config.load import config_dtype, load_config
    from ara_jax.config.schema import sim_settings

    cfg = load_config(None, tuple(args.set), None)
    scenario = build_scenario(cfg, config_dtype(cfg))
    settings = sim_settings(cfg)
    t0 = time.perf_counter()
    lowered = _SIMULATE.lower(scenario, settings, not args.no_trajectory)
    t1 = time.perf_counter()
    c0 = time.process_time()
    compiled = lowered.compile()
    t2, c1 = time.perf_counter(), time.process_time()
    out = jax.block_until_ready(compiled(scenario))
    t3 = time.perf_counter()
    rms = np.asarray(out.metrics.rms_error_settled).tolist()
    print(f"XLA_FLAGS={flags!r} {' '.join(args.set)}")
    print(
        f"trace and lower {t1 - t0:.2f} s, compile {t2 - t1:.2f} s (CPU {c1 - c0:.2f} s), "
        f"run {t3 - t2:.3f} s; rms_error_settled {rms}; {cpu_model()}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
