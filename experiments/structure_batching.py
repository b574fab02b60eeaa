"""Structure search: node counts tuned as one batch against one after another, side by side.

For the training and validation sets of experiments/tune_paper.toml (16 and 4 scenarios of 3 s)
and ``[tune.structure] nodes = [3, 5, 7, 9, 11]``, runs the same few optimiser steps per count
twice in one process: all counts as one vmapped batch (``batched = true``, the default) and each
count alone in turn (``batched = false``), for the gradient (reverse mode, per-node parameters)
and for CMA-ES. Reports the wall time of the steps and of the whole search (compilation
included), their ratio, the gradient's compile time (with its first call),
and the largest difference between the two runs' validation losses (the batched run is each
count's own run; tests check it to 1e-9 in float64).

    python experiments/structure_batching.py [--steps 4] [--out out/structure_batching]
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

from ara_jax.config.load import load_raw
from ara_jax.config.schema import resolve
from ara_jax.config.tune import make_problem, method_of, parse_tune
from ara_jax.tune.tune import optimise

jax.config.update("jax_enable_x64", True)  # a program of its own: float64 as the command runs

NODES = [3, 5, 7, 9, 11]


def search(raw, batched: bool):
    spec = parse_tune(raw, resolve(raw))
    probs = [make_problem(raw, spec, nodes=n).problem for n in spec.nodes]
    how = method_of(spec)
    quiet = lambda s: None  # noqa: E731
    t0 = time.perf_counter()
    if batched:
        runs, timing = optimise(probs, *how, None, False, quiet)
        steps_s = max(h[-1]["wall_s"] for _, h, _ in runs)
    else:
        outs = [optimise([p], *how, None, False, quiet) for p in probs]
        runs, timing = [o[0][0] for o in outs], outs[0][1]  # the first count compiles
        steps_s = sum(h[-1]["wall_s"] for _, h, _ in runs)
    compile_s = timing.get("compile_gradient_s")  # the gradient's compile + first call
    return {
        "total_s": time.perf_counter() - t0,
        "steps_s": steps_s,
        "compile_s": compile_s,
        "val": [b for *_, b in runs],
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--out", default="out/structure_batching")
    args = ap.parse_args(argv)
    base = load_raw(Path(__file__).with_name("tune_paper.toml"))
    base["tune"].update(steps=args.steps, patience=0, gradient="reverse")
    base["tune"]["structure"] = {"nodes": NODES}
    rows = []
    for method in ("gradient", "cmaes"):
        raw = copy.deepcopy(base)
        raw["tune"]["method"] = method
        seq = search(raw, batched=False)
        bat = search(raw, batched=True)
        diff = float(np.max(np.abs(np.subtract(seq["val"], bat["val"])) / np.abs(seq["val"])))
        row = {
            "method": method,
            "steps": args.steps,
            "sequential_steps_s": seq["steps_s"],
            "batched_steps_s": bat["steps_s"],
            "steps_speedup": seq["steps_s"] / bat["steps_s"],
            "sequential_total_s": seq["total_s"],
            "batched_total_s": bat["total_s"],
            "total_speedup": seq["total_s"] / bat["total_s"],
            "max_rel_val_difference": diff,
            "sequential_compile_s": seq["compile_s"],
            "batched_compile_s": bat["compile_s"],
        }
        rows.append(row)
        print(
            f"{method}: steps {seq['steps_s']:.1f} s one after another, {bat['steps_s']:.1f} s "
            f"batched ({row['steps_speedup']:.2f}x); whole search {seq['total_s']:.1f} s vs "
            f"{bat['total_s']:.1f} s ({row['total_speedup']:.2f}x); validation losses equal "
            f"to {diff:.1e}"
            + (
                f"; gradient compile + first call {seq['compile_s']:.1f} s alone, "
                f"{bat['compile_s']:.1f} s batched"
                if method == "gradient"
                else ""
            ),
            flush=True,
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.processor() or platform.machine(), "jax": jax.__version__}
    (out / "structure_batching.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
