"""Cost of one gradient of the tuning loss against one forward pass, side by side in one run.

For the training set of experiments/tune_paper.toml (16 scenarios of 3 s by default) and two
parameter sets (5: width, centre scale and the three gammas; 80: per-node centres, widths and
gammas), times the forward pass and each way of computing its gradient:

* forward mode (one tangent per parameter, batched; what ``gradient = "forward"`` runs),
* reverse mode through JAX's transpose of the checkpointed loop (``adjoint="checkpoint"``),
* reverse mode through the discrete adjoint (``adjoint="discrete"``; ``gradient = "reverse"``),

and reports the ratio to the forward pass, the compile time, and XLA's temporary buffer size of
each compiled program (``memory_analysis``; how memory grows with the number of steps).

    python experiments/gradient_cost.py [--samples 16] [--t-final 3.0] [--out out/gradient_cost]

``--problem learned`` does the same for the learned basis (issue 26, docs/learned.md): the training
set of experiments/tune_learned.toml (the actuated, noisy problem, an MLP per network, every
weight and the gains tuned) beside the same problem with the Gaussian basis (7 nodes, the
parameters of tune_actuated.toml), with the tuner's own reverse-mode program (each scenario's
gradient: the parameters given a lane axis) beside the gradient of the aggregate with the
parameters shared by the lanes.

    python experiments/gradient_cost.py --problem learned --samples 12 --t-final 1.0
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

import ara_jax as aj
from ara_jax.config.load import load_raw
from ara_jax.config.tune import PROBE_PARAMS, make_problem, parse_tune
from ara_jax.tune.tune import forward_value_and_grad

jax.config.update("jax_enable_x64", True)  # a program of its own: float64 as the command runs

FIVE = list(PROBE_PARAMS)


def measure(fn, theta, batch, repeats=3):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(theta, batch).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(theta, batch))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(theta, batch))
        runs.append(time.perf_counter() - t0)
    mem = compiled.memory_analysis()
    temp = getattr(mem, "temp_size_in_bytes", None) if mem is not None else None
    return {"run_s": min(runs), "compile_s": compile_s, "temp_bytes": temp}


def _ways(label, name, n, ways, fwd, theta, batch):
    """Each way's row (its time against the forward pass ``fwd``), printed as it is measured."""
    rows = []
    for way, fn in ways.items():
        m = measure(fn, theta, batch)
        m["ratio"] = m["run_s"] / fwd["run_s"]
        rows.append({"problem": name, "params": n, "way": way, **m})
        print(
            f"{label}{n} params: {way}: {m['run_s']:.3f} s = {m['ratio']:.2f}x forward, "
            f"compile {m['compile_s']:.1f} s, temp {m['temp_bytes'] / 2**20:.1f} MiB",
            flush=True,
        )
    return rows


def learned(args):
    """Rows of the learned-basis comparison (``--problem learned``)."""
    from ara_jax.tune.tune import ReverseGradient

    rows = []
    base = load_raw(Path(__file__).with_name("tune_learned.toml"))
    base["tune"]["t_final"] = args.t_final
    base["tune"]["train"]["samples"] = args.samples
    gauss = copy.deepcopy(base)
    gauss["controller"]["rbf"]["basis"] = "gaussian"
    del gauss["controller"]["mlp"]
    gauss["tune"]["params"] = [k for k in base["tune"]["params"] if k != "controller.mlp"] + [
        f"controller.rbf.{k}_{n}" for k in ("centres", "width") for n in "MCG"
    ]
    for name, r in (("mlp", base), ("gaussian", gauss)):
        prob = make_problem(r, parse_tune(r)).problem
        batch = prob.batches["train"]
        theta = {k: jnp.asarray(v, prob.dtype) for k, v in prob.theta0.items()}
        n = int(ravel_pytree(theta)[0].size)
        fwd = measure(prob.loss_fn(), theta, batch)
        rows.append({"problem": name, "params": n, "way": "forward pass", **fwd, "ratio": 1.0})
        print(f"{name}, {n} params: forward pass {fwd['run_s']:.3f} s", flush=True)
        per_scenario = ReverseGradient().scenario_value_and_grad(prob)
        ways = {
            "reverse, each scenario's gradient (the tuner's)": per_scenario,
            "reverse, the aggregate's gradient, parameters shared": jax.value_and_grad(
                prob.loss_fn(aj.DiscreteAdjoint())
            ),
        }
        rows += _ways(f"{name}, ", name, n, ways, fwd, theta, batch)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--t-final", type=float, default=3.0)
    ap.add_argument("--problem", choices=("paper", "learned"), default="paper")
    ap.add_argument("--out", default="out/gradient_cost")
    args = ap.parse_args(argv)
    if args.problem == "learned":
        rows = learned(args)
        return _write(args, rows)
    raw = load_raw(Path(__file__).with_name("tune_paper.toml"))
    raw["tune"]["method"] = "gradient"
    raw["tune"]["t_final"] = args.t_final
    raw["tune"]["train"]["samples"] = args.samples
    rows = []
    for name, params in (("5", FIVE), ("80", None)):
        r = copy.deepcopy(raw)
        if params:
            r["tune"]["params"] = params
        prob = make_problem(r, parse_tune(r)).problem
        batch = prob.batches["train"]
        theta = {k: jnp.asarray(v, prob.dtype) for k, v in prob.theta0.items()}
        n = int(ravel_pytree(theta)[0].size)
        fwd = measure(prob.loss_fn(), theta, batch)
        ways = {}
        if n <= 32:
            ways["forward mode"] = forward_value_and_grad(prob.loss_fn())
        ways["reverse, checkpoint"] = jax.value_and_grad(prob.loss_fn(aj.CheckpointAdjoint()))
        ways["reverse, discrete adjoint"] = jax.value_and_grad(prob.loss_fn(aj.DiscreteAdjoint()))
        rows.append({"problem": name, "params": n, "way": "forward pass", **fwd, "ratio": 1.0})
        print(f"{n} params: forward pass {fwd['run_s']:.3f} s", flush=True)
        rows += _ways("", name, n, ways, fwd, theta, batch)
    return _write(args, rows)


def _write(args, rows):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "problem": args.problem,
        "samples": args.samples,
        "t_final": args.t_final,
        "machine": platform.processor() or platform.machine(),
        "jax": jax.__version__,
        "devices": str(jax.devices()),
    }
    (out / "gradient_cost.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"wrote {out / 'gradient_cost.json'}")


if __name__ == "__main__":
    main()
