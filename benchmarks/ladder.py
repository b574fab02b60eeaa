"""What made the sweep faster (docs/benchmarks.md): the same sweep run by successive commits.

    python benchmarks/ladder.py [--batch 4096] [--threads 1]
    python benchmarks/ladder.py --commits 0ce0464 HEAD [--repeat 2]   # an A/B of two commits

Each rung checks out one commit into a temporary git worktree and runs, in a fresh process
with the rung's ``XLA_FLAGS``, ``run_sweep`` of case 7.2 over ``--batch`` payloads at the default
precision with ``--threads`` host threads; trajectory-steps/s from the slope between the 0.2 s
and 0.6 s horizons (best of 2 at each). The rungs run one after the other in one invocation, so
their ratios are comparable; the machine's speed still drifts by 10-30% over minutes. With
``--commits``, those commits instead, each with the command's XLA options, interleaved
``--repeat`` times (A B A B), so that a drift hits both alike.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SMALL = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=100000000"
WIDE = "--xla_cpu_prefer_vector_width=512"
RUNGS = [
    ("2fc2b17", "", "before: every value batched, no XLA option"),
    ("fc61202", "", "values no axis sets shared (unbatched)"),
    ("fc61202", SMALL, "+ XLA small-loop option (one function per time loop)"),
    ("fc61202", f"{SMALL} {WIDE}", "+ 512-bit vectors"),
    ("55952b0", f"{SMALL} {WIDE}", "+ float32 sincos (no libm call per element)"),
    ("a4d7bd5", f"{SMALL} {WIDE}", "+ the divergence flag computed once a step"),
    ("HEAD", "", "today's code, no XLA option (a script that imports ara_jax)"),
    ("HEAD", f"{SMALL} {WIDE}", "today's code as `ara-jax sweep` runs it"),
]

PROBE = r"""
import sys, time
import jax
jax.config.update("jax_enable_x64", True)  # as the command runs (older commits: at import)
sys.path.insert(0, sys.argv[1] + "/benchmarks")
sys.path.insert(1, sys.argv[1])
from run import sweep_config
from ara_jax.config.schema import resolve
try:  # the layout since the folders became the layers
    from ara_jax.app.sweep import run_sweep
    from ara_jax.config.sweep import parse_sweep
except ImportError:  # commits before it
    from ara_jax.sweeps.run import run_sweep
    from ara_jax.sweeps.spec import parse_sweep
B, threads = int(sys.argv[2]), int(sys.argv[3])
walls = []
for T in (0.2, 0.6):
    raw = sweep_config(B, T)
    cfg = resolve(raw)
    spec = parse_sweep(raw, cfg)
    run_sweep(cfg, spec, None, progress=False, threads=threads)
    best = 1e9
    for _ in range(2):
        t0 = time.perf_counter()
        run_sweep(cfg, spec, None, progress=False, threads=threads)
        best = min(best, time.perf_counter() - t0)
    walls.append(best)
print(B * 2000 / (walls[1] - walls[0]))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--commits", nargs="+", help="an A/B of these commits instead of the ladder")
    ap.add_argument("--repeat", type=int, default=2, help="with --commits: rounds (A B A B)")
    args = ap.parse_args(argv)
    rungs = RUNGS
    if args.commits:
        flags = f"{SMALL} {WIDE}"
        rungs = [(c, flags, "as `ara-jax sweep` runs it") for c in args.commits] * args.repeat
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from machine import cpu_model

    print(f"CPU: {cpu_model()}; B = {args.batch}, {args.threads} thread(s), compensated")
    print("| commit | XLA options | change | trajectory-steps/s | vs first |")
    print("|---|---|---|---|---|")
    first = None
    with tempfile.TemporaryDirectory() as tmp:
        for commit, flags, what in rungs:
            tree = Path(tmp) / commit
            if not tree.exists():
                subprocess.run(
                    ["git", "-C", str(ROOT), "worktree", "add", "-f", "--detach", str(tree)]
                    + [commit],
                    check=True,
                    capture_output=True,
                )
            env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
            r = subprocess.run(
                [sys.executable, "-c", PROBE, str(tree), str(args.batch), str(args.threads)],
                env=env,
                capture_output=True,
                text=True,
            )
            if r.returncode:
                print(f"| {commit} | {flags or 'none'} | {what} | failed | |")
                print(r.stderr[-1000:], file=sys.stderr)
                continue
            rate = float(r.stdout.split()[-1])
            first = first or rate
            named = (("small-loop", SMALL), ("512-bit", WIDE))
            opts = " + ".join(n for n, f in named if f in flags)
            print(f"| {commit} | {opts or 'none'} | {what} | {rate:.3g} | {rate / first:.2f} |")
        subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], capture_output=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
