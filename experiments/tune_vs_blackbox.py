"""Gradient (optax) against CMA-ES (evosax) against Optuna (TPE): same loss, same simulator,
same wall-clock budget, on two problems:

* "5 parameters": one width, one centre scale and the three adaptation gains (log-parametrised);
* "per node": a centre per node and input and a width per node for every network, plus the three
  gains (80 parameters).

Each method minimises the training loss of experiments/tune_paper.toml's scenario set; the plot
shows the best training loss found against wall time, the table the best loss at the budget.
A fourth method is a hybrid none of the libraries offers alone: CMA-ES for the first half of the
budget, then Adam from CMA-ES's best candidate for the second half.

    python experiments/tune_vs_blackbox.py --budget 60 --out out/tune_vs_blackbox
    # the actuated, noisy problem with the study's own parameters (one problem):
    python experiments/tune_vs_blackbox.py --config experiments/tune_actuated.toml \
        --problems study --budget 120 --out out/tune_vs_blackbox_actuated

Optuna comes with the ``.[bench]`` extra, evosax with ``.[es]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ara_jax.config.load import load_raw
from ara_jax.config.schema import resolve
from ara_jax.config.tune import PROBE_PARAMS, _optimizer, make_problem, parse_tune
from ara_jax.tune.tune import _compiled

FIVE = list(PROBE_PARAMS)
PER_NODE = [
    *(f"controller.rbf.centres_{n}" for n in "MCG"),
    *(f"controller.rbf.width_{n}" for n in "MCG"),
    *(f"controller.rbf.gamma_{n}" for n in "MCG"),
]


def make(params, config):
    raw = load_raw(config, [])
    raw["tune"]["params"] = params
    spec = parse_tune(raw, resolve(raw))
    prob = make_problem(raw, spec).problem
    loss_j, vg_j, pop_j = _compiled(prob)
    train = prob.batches["train"]
    theta0 = {k: jnp.asarray(v, prob.dtype) for k, v in prob.theta0.items()}
    return prob, spec, loss_j, vg_j, pop_j, train, theta0


def gradient(prob, spec, loss_j, vg_j, train, theta0, budget, t_offset=0.0):
    opt = _optimizer(spec)
    state = opt.init(theta0)
    theta, best, trace = theta0, np.inf, []
    jax.block_until_ready(vg_j(theta, train))  # compile outside the budget
    t0 = time.perf_counter() - t_offset
    while time.perf_counter() - t0 < budget:
        loss, g = vg_j(theta, train)
        best = min(best, float(loss))
        trace.append((time.perf_counter() - t0, best))
        upd, state = opt.update(g, state, theta)
        theta = jax.tree_util.tree_map(lambda a, b: a + b, theta, upd)
    return trace


def cmaes(spec, pop_j, train, theta0, budget, popsize=16, keep=None):
    from evosax.algorithms import CMA_ES

    flat0, unravel = ravel_pytree(theta0)
    es = CMA_ES(population_size=popsize, solution=flat0)
    params = es.default_params.replace(std_init=spec.sigma)
    key = jax.random.key(0)
    state = es.init(key, flat0, params)
    ask, tell = jax.jit(es.ask), jax.jit(es.tell)
    evaluate = jax.jit(lambda pop: pop_j(jax.vmap(unravel)(pop), train))
    pop, _ = ask(key, state, params)
    jax.block_until_ready(evaluate(pop))
    best, trace = np.inf, []
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < budget:
        key, ka, kt = jax.random.split(key, 3)
        pop, state = ask(ka, state, params)
        fit = evaluate(pop)
        state, _ = tell(kt, pop, fit, state, params)
        i = int(jnp.argmin(fit))
        if float(fit[i]) < best and keep is not None:
            keep["theta"] = unravel(pop[i])
        best = min(best, float(fit[i]))
        trace.append((time.perf_counter() - t0, best))
    return trace


def hybrid(prob, spec, loss_j, vg_j, pop_j, train, theta0, budget, popsize=16):
    """CMA-ES for half the budget, then Adam from its best candidate for the other half."""
    keep = {"theta": theta0}
    first = cmaes(spec, pop_j, train, theta0, budget / 2, popsize, keep)
    t_half = first[-1][0] if first else 0.0
    second = gradient(prob, spec, loss_j, vg_j, train, keep["theta"], budget - t_half, t_half)
    best = first[-1][1] if first else np.inf
    return first + [(t, min(b, best)) for t, b in second]


def optuna_tpe(loss_j, train, theta0, budget, spread=1.0):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    flat0, unravel = ravel_pytree(theta0)
    x0 = np.asarray(flat0)
    jax.block_until_ready(loss_j(theta0, train))
    trace = []
    t0 = time.perf_counter()

    def objective(trial):
        x = np.array(
            [trial.suggest_float(f"x{i}", v - spread, v + spread) for i, v in enumerate(x0)]
        )
        val = float(loss_j(unravel(jnp.asarray(x, flat0.dtype)), train))
        best = min([val] + [b for _, b in trace[-1:]])
        trace.append((time.perf_counter() - t0, best))
        return val

    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=0))
    study.enqueue_trial({f"x{i}": float(v) for i, v in enumerate(x0)})
    study.optimize(objective, timeout=budget)
    return trace


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--budget", type=float, default=60.0, help="seconds per method and problem")
    ap.add_argument("--out", default="out/tune_vs_blackbox")
    ap.add_argument("--config", default=str(Path(__file__).parent / "tune_paper.toml"))
    ap.add_argument(
        "--problems",
        choices=("probe", "study"),
        default="probe",
        help="probe: the 5-parameter and the per-node problems; study: the config's own params",
    )
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = {}
    if a.problems == "study":
        own = list(load_raw(a.config, [])["tune"]["params"])
        problems = [(f"{Path(a.config).stem}'s parameters", own)]
    else:
        problems = [("5 parameters", FIVE), ("per node (80 parameters)", PER_NODE)]
    for name, params in problems:
        prob, spec, loss_j, vg_j, pop_j, train, theta0 = make(params, a.config)
        popsize = spec.population
        n = int(ravel_pytree(theta0)[0].size)
        start = float(loss_j(theta0, train))
        print(f"{name}: {n} parameters, starting loss {start:.6g}", flush=True)
        traces = {
            "gradient (adam)": gradient(prob, spec, loss_j, vg_j, train, theta0, a.budget),
            "CMA-ES (evosax)": cmaes(spec, pop_j, train, theta0, a.budget, popsize),
            "TPE (optuna)": optuna_tpe(loss_j, train, theta0, a.budget),
            "CMA-ES then Adam": hybrid(
                prob, spec, loss_j, vg_j, pop_j, train, theta0, a.budget, popsize
            ),
        }
        results[name] = {
            "n_params": n,
            "start": start,
            "best": {m: t[-1][1] for m, t in traces.items()},
            "evaluations": {m: len(t) for m, t in traces.items()},
        }
        print(json.dumps(results[name], indent=1), flush=True)
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for m, t in traces.items():
            ts, bs = zip(*t)
            ax.semilogy(ts, bs, label=m)
        ax.axhline(start, color="0.6", ls=":", label="paper settings")
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel("best training loss")
        ax.set_title(f"{name}, {a.budget:g} s each")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.savefig(out / f"loss_vs_time_{n}.png", dpi=120, bbox_inches="tight")
        plt.close(fig)
    (out / "results.json").write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
