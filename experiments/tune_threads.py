"""The tuner on one host thread and on every core, side by side (issue 27, docs/tuning.md).

    python experiments/tune_threads.py                       # both studies, threads 1 and N
    python experiments/tune_threads.py --only gradient       # the shortened gradient run alone

Runs ``ara-jax tune`` as a subprocess for each thread count (each its own process: its own
compilation, no cache between them), one after another, nothing else running:

* ``experiments/tune_actuated.toml`` as shipped (CMA-ES, 5 node counts as one batch, the
  held-out grid of 1,000 scenarios);
* ``experiments/tune_paper.toml`` with ``method = "gradient"`` and ``--steps`` steps (reverse
  mode through the discrete adjoint, 80 parameters).

For each: the whole run's wall time and CPU time (the child's, every thread's), the training
steps' CPU / wall (history.csv's ``step_s`` and ``step_cpu_s``, from step 2 on: step 1 also
compiles the population's program), the median step time, and whether the tuned.json
``controller`` and ``metrics`` sections are equal bit for bit between the thread counts.
Writes the table to stdout and ``--out/tune_threads.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from machine import cpu_model  # noqa: E402


def run_tune(config: Path, out: Path, threads: int, sets: list[str]) -> dict:
    cmd = [sys.executable, "-m", "ara_jax", "tune", str(config), "--out", str(out), "--force"]
    cmd += ["--threads", str(threads)]
    for s in sets:
        cmd += ["--set", s]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    with open(out / "history.csv") as f:
        hist = list(csv.DictReader(f))
    steps = [(float(h["step_s"]), float(h["step_cpu_s"])) for h in hist]
    later = steps[1:] or steps
    doc = json.loads((out / "tuned.json").read_text())
    med = sorted(w for w, _ in later)[len(later) // 2]
    return {
        "threads": threads,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps": len(steps),
        "train_steps_wall_s": sum(w for w, _ in later),
        "train_steps_cpu_over_wall": sum(c for _, c in later) / sum(w for w, _ in later),
        "median_step_s": med,
        "controller": doc["controller"],
        "metrics": doc["metrics"],
        "tuning_wall_s": doc["provenance"]["wall_s"],
        "tuning_cpu_s": doc["provenance"]["cpu_s"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--steps", type=int, default=4, help="steps of the gradient run")
    ap.add_argument("--only", choices=("actuated", "gradient"))
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "tune_threads")
    args = ap.parse_args()
    studies = {
        "actuated": (ROOT / "experiments" / "tune_actuated.toml", []),
        "gradient": (
            ROOT / "experiments" / "tune_paper.toml",
            ["tune.method=gradient", f"tune.steps={args.steps}"],
        ),
    }
    if args.only:
        studies = {args.only: studies[args.only]}
    report = {"cpu": cpu_model(), "cores": len(os.sched_getaffinity(0)), "studies": {}}
    for name, (config, sets) in studies.items():
        runs = {}
        for n in (1, args.threads):
            print(f"{name}: --threads {n} ...", file=sys.stderr, flush=True)
            runs[n] = run_tune(config, args.out / f"{name}_{n}", n, sets)
        one, many = runs[1], runs[args.threads]
        report["studies"][name] = {
            "runs": {
                str(n): {k: v for k, v in r.items() if k not in ("controller", "metrics")}
                for n, r in runs.items()
            },  # fmt: skip
            "same_controller": one["controller"] == many["controller"],
            "same_metrics": one["metrics"] == many["metrics"],
            "wall_ratio": many["wall_s"] / one["wall_s"],
            "step_ratio": many["median_step_s"] / one["median_step_s"],
        }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "tune_threads.json").write_text(json.dumps(report, indent=2))
    print(f"{report['cpu']}, {report['cores']} CPUs")
    print(
        "| study | threads | whole run wall | CPU | training steps CPU / wall | median step "
        "| same tuned.json controller, metrics |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, s in report["studies"].items():
        for n, r in s["runs"].items():
            same = f"{s['same_controller']}, {s['same_metrics']}" if n != "1" else ""
            print(
                f"| {name} | {n} | {r['wall_s']:.1f} s | {r['cpu_s']:.1f} s | "
                f"{r['train_steps_cpu_over_wall']:.2f} | {r['median_step_s']:.2f} s | {same} |"
            )
        print(f"| {name} | ratio | {s['wall_ratio']:.2f}x | | | {s['step_ratio']:.2f}x | |")


if __name__ == "__main__":
    main()
