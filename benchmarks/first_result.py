"""How long a user waits for a first result: ``ara-jax simulate`` (case 7.2, the default
config), ``ara-jax sweep`` of the README's 64-payload grid and ``ara-jax demo``, each timed as a
new process from the shell, with an empty compilation cache (cold: a fresh folder each time) and
with the cache the previous run left (warm).

    python benchmarks/first_result.py [--repeat 3] [--demo-repeat 1] [--skip-demo]
    python benchmarks/first_result.py --commits cfe5537 HEAD [--repeat 3] [--command demo]

Prints the median, the smallest and the largest wall time of each command in each cache state.
The runs happen one after another on the same machine, nothing else should run beside them.
With ``--commits``, an A/B: each commit checked out into a temporary git worktree, one command
(the demo by default) run cold by each in turn (A B A B ...), and the ratio of the medians; the
commits share this checkout's environment.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

COMMANDS = {
    "simulate (case 7.2, 10 s)": ["simulate"],
    "sweep (64 payloads, 10 s each)": ["sweep", str(ROOT / "experiments/tour/payloads.toml")],
    "demo": ["demo"],
    "demo --serial (one process)": ["demo", "--serial"],
}


def timed(args: list[str], cache: Path, out: Path, root: Path = ROOT) -> float:
    """Wall seconds of ``ara-jax ARGS --out OUT`` as a new process, ``cache`` its cache folder,
    run in ``root`` (whose ``ara_jax`` it imports: ``python -m`` puts it first on the path)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["XDG_CACHE_HOME"] = str(cache)
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "ara_jax", *args, "--out", str(out)],
                         env=env, capture_output=True, text=True, cwd=root)  # fmt: skip
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{res.stderr[-2000:]}")
    return wall


def measure(args: list[str], repeat: int, work: Path) -> dict[str, list[float]]:
    cold, warm = [], []
    slug = "-".join(a.strip("-") for a in args if not a.endswith(".toml"))
    for i in range(repeat):
        cache = work / f"cold-{slug}-{i}"
        cold.append(timed(args, cache, work / f"out-{slug}-c{i}"))
    cache = work / f"cold-{slug}-0"  # the first cold run filled it
    for i in range(repeat):
        warm.append(timed(args, cache, work / f"out-{slug}-w{i}"))
    return {"cold": cold, "warm": warm}


def compare(commits: list[str], command: str, repeat: int, work: Path) -> None:
    """The A/B of ``--commits``: ``command`` cold (an empty cache each run), the commits in turn."""
    trees = {c: work / f"tree-{j}" for j, c in enumerate(commits)}
    walls = {c: [] for c in commits}
    try:
        for c, tree in trees.items():
            r = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-f", "--detach",
                                str(tree), c], capture_output=True, text=True)  # fmt: skip
            if r.returncode != 0:
                last = (r.stderr.strip().splitlines() or ["git worktree add failed"])[-1]
                print(f"--commits: cannot check out {c!r}: {last}", file=sys.stderr)
                raise SystemExit(2)
        for i in range(repeat):
            for j, (c, tree) in enumerate(trees.items()):
                slug = f"{i}-{j}"
                walls[c].append(
                    timed([command], work / f"cache-{slug}", work / f"out-{slug}", tree)
                )
                print(f"round {i + 1}  {c:12s} {walls[c][-1]:7.1f} s", flush=True)
    finally:
        for tree in trees.values():
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                           capture_output=True)  # fmt: skip
    med = {c: statistics.median(w) for c, w in walls.items()}
    for c, w in walls.items():
        runs = ", ".join(f"{x:.1f}" for x in w)
        print(f"{c:12s} ara-jax {command} cold: median {med[c]:.1f} s ({runs})")
    first = commits[0]
    for c in commits[1:]:
        print(f"{first} / {c}: {med[first] / med[c]:.2f}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--demo-repeat", type=int, default=1)
    p.add_argument("--skip-demo", action="store_true")
    p.add_argument("--commits", nargs="+", help="an A/B of these commits (cold runs, in turn)")
    p.add_argument("--command", default="demo", choices=["demo", "simulate"],
                   help="with --commits: the command compared")  # fmt: skip
    a = p.parse_args(argv)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from machine import cpu_model

    print(f"CPU: {cpu_model()}, {os.cpu_count()} CPUs")
    if a.commits:
        with tempfile.TemporaryDirectory() as tmp:
            compare(a.commits, a.command, a.repeat, Path(tmp))
        return 0
    print(f"{'command':34s} {'cache':5s} {'median s':>9s} {'min':>7s} {'max':>7s}  runs")
    with tempfile.TemporaryDirectory() as tmp:
        for name, args in COMMANDS.items():
            if args[0] == "demo" and a.skip_demo:
                continue
            n = a.demo_repeat if args[0] == "demo" else a.repeat
            for state, walls in measure(args, n, Path(tmp)).items():
                print(f"{name:34s} {state:5s} {statistics.median(walls):9.1f} "
                      f"{min(walls):7.1f} {max(walls):7.1f}  "
                      + ", ".join(f"{w:.1f}" for w in walls), flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
