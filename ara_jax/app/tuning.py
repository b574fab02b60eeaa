"""Running a tuning study: ``[tune]`` made into problems (config), optimised (tune), the result
evaluated before and after on every scenario set and made into the tuned.json document. The
files are ``app/tune.py``'s."""

from __future__ import annotations

import copy
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._version import __version__
from ..batch.envelope import compare, feasible_grid
from ..batch.run import cpu_threads, on_threads
from ..config.build import params_from_config
from ..config.gains import gains_from_params
from ..config.schema import key_unit, resolve, sim_settings
from ..config.sweep import SweepSpec, config_hash, sweep_axes, sweep_base
from ..config.tune import (
    TuneSpec,
    baseline_losses,
    baseline_raw,
    config_values,
    make_problem,
    method_of,
    tune_hash,
    tuned_raw,
)
from ..io.files import to_jsonable
from ..tune.tune import Programs, optimise
from .sweep import sweep_config

__all__ = ["TuneResult", "tune_config", "evaluate", "envelope_block"]


def evaluate(cfg: dict, sspec: SweepSpec, params=None, threads: int | None = None) -> dict:
    """Metrics of a resolved config over a scenario set, with its own sign and ``sim.t_final``
    (``params``: its tree with other values, tuned gains; default the config's own), a sweep on
    ``threads`` host threads (default one per CPU). A raw config is resolved first."""
    if "sim.t_final" not in cfg:
        cfg = resolve(cfg)
    res = sweep_config(cfg, sspec, None, progress=False, params=params, threads=threads)
    ok = np.asarray([s == "ok" for s in res.status])
    m = res.metrics
    out = {"scenarios": int(len(ok)), "diverged": int((~ok).sum())}
    if set(WHOLE_ROBOT) <= set(res.metric_names):  # its loop reports the whole robot's
        return {**out, **_free_figures(m, ok), **_joint_figures(m, ok)}

    def per_joint(x, fn):
        return _per_joint(x, ok, fn)

    def mean(x):
        return float(np.mean(x[ok])) if ok.any() else None

    e = m["rms_error_settled"]
    return {
        **out,
        **_joint_figures(m, ok),
        "max_abs_error_median": per_joint(m["max_abs_error"], np.median),
        "torque_variation_median": per_joint(m["torque_variation"], np.median),
        "saturation_fraction_mean": per_joint(m["saturation_fraction"], np.mean),
        "rms_error_settled_max": float(np.max(e[ok])) if ok.any() else None,
        "rms_torque_mean": mean(m["rms_torque"]),
        "torque_variation_mean": mean(m["torque_variation"]),
    }


def _p95(x, axis=0):
    return np.percentile(x, 95, axis=axis)


def _per_joint(x, ok, fn):
    """``fn`` over the scenarios that did not diverge, a value per joint (None if none)."""
    return [float(v) for v in fn(x[ok], axis=0)] if ok.any() else None


#: A free base's scenario-set figures: ``(figure, the metric it reads, how)``.
FREE_FIGURES = (
    ("ee_error_rms_settled_median", "ee_error_rms_settled", np.median),
    ("ee_error_rms_settled_p95", "ee_error_rms_settled", _p95),
    ("ee_error_rms_settled_worst", "ee_error_rms_settled", np.max),
    ("ee_error_rms_settled_mean", "ee_error_rms_settled", np.mean),
    ("ee_error_max_worst", "ee_error_max", np.max),
    ("base_position_error_max_median", "base_position_error_max", np.median),
    ("base_position_error_max_worst", "base_position_error_max", np.max),
    ("tilt_max_worst", "tilt_max", np.max),
    ("rotor_saturation_fraction_mean", "rotor_saturation_fraction", np.mean),
    ("thrust_max_used_worst", "thrust_max_used", np.max),
)
#: The whole robot's metrics those figures read: a loop that reports them gets them.
WHOLE_ROBOT = tuple(dict.fromkeys(name for _, name, _ in FREE_FIGURES))


def _free_figures(m: dict, ok: np.ndarray) -> dict:
    """A free base's scenario-set figures (:data:`FREE_FIGURES`): the end effector's settled
    RMS error (m) median, 95th percentile, worst and mean; the body's largest excursion (m) and
    tilt (rad); the share of saturated rotor commands; the largest thrust."""
    return {fig: float(fn(m[name][ok])) if ok.any() else None for fig, name, fn in FREE_FIGURES}


def _joint_figures(m: dict, ok: np.ndarray) -> dict:
    """The arm's joint figures either base reports (rad, N m): the settled RMS error's median,
    95th percentile, worst and mean, the worst |e| and |tau|."""
    e = m["rms_error_settled"]
    return {
        "rms_error_settled_median": _per_joint(e, ok, np.median),
        "rms_error_settled_p95": _per_joint(e, ok, _p95),
        "rms_error_settled_worst": _per_joint(e, ok, np.max),
        "max_abs_error_worst": _per_joint(m["max_abs_error"], ok, np.max),
        "max_abs_torque_worst": _per_joint(m["max_abs_torque"], ok, np.max),
        "rms_error_settled_mean": float(np.mean(e[ok])) if ok.any() else None,
    }


def envelope_block(raw: dict, spec: TuneSpec, cfg_t: dict, tree, threads=None) -> dict | None:
    """The tuned gains against the baseline over ``tune.envelope``'s grid (its ends, edges and
    corners included): tuned.json's ``envelope`` block (:mod:`ara_jax.config.gains` documents
    it). Both sets of gains run every grid scenario with the evaluation's own sign and horizon
    (``cfg_t`` and its tuned ``tree``; the baseline: the config's gains, or ``tune.baseline``'s);
    the ratio of their settled RMS errors, per joint (and the end effector's on a free base), is
    summarised over the scenarios that are feasible (:func:`~ara_jax.batch.envelope.feasible_grid`)
    and that neither diverged on. None without an envelope."""
    env = spec.envelope
    if env is None:
        return None
    cfg_b = resolve(baseline_raw(raw, spec))
    table = "tune.envelope"
    feas = feasible_grid(
        sweep_base(cfg_b, env), sweep_axes(cfg_b, env, table), env.values(), sim_settings(cfg_b)
    )
    each = -(-(threads or cpu_threads()) // 2)  # the two sweeps at once, the threads shared
    runs = dict(zip(("baseline", "tuned"), on_threads([
        lambda: sweep_config(cfg_b, env, None, progress=False, threads=each),
        lambda: sweep_config(cfg_t, env, None, progress=False, params=tree, threads=each),
    ], threads, "ara-jax-evaluate")))  # fmt: skip
    ok = feas.feasible.copy()
    for r in runs.values():
        ok &= np.asarray([st == "ok" for st in r.status])
    e = {k: r.metrics["rms_error_settled"] for k, r in runs.items()}
    per = compare(e["tuned"], e["baseline"], ok)
    joints = [{k: per[k][j] if per[k] is not None else None for k in per} for j in range(2)]
    worse = np.any(e["tuned"][ok] > e["baseline"][ok], axis=1)
    block = {
        "axes": [
            {"key": a.key, "start": a.start, "stop": a.stop, "num": a.num, "unit": key_unit(a.key)}
            for a in env.axes
        ],
        "baseline": spec.baseline or "config",
        "metric": "rms_error_settled",
        "scenarios": int(len(ok)),
        "feasible": int(feas.feasible.sum()),
        "compared": int(ok.sum()),
        "joints": joints,
        "worse_fraction": float(worse.mean()) if ok.any() else None,
        "grid": {
            "values": feas.values,
            "feasible": feas.feasible,
            "margin": feas.margin,
            "tuned": e["tuned"],
            "baseline": e["baseline"],
        },
    }
    if "ee_error_rms_settled" in runs["tuned"].metrics:  # a free base: the end effector too
        ee = {k: r.metrics["ee_error_rms_settled"] for k, r in runs.items()}
        block["end_effector"] = compare(ee["tuned"], ee["baseline"], ok)
    return to_jsonable(block)


class TuneResult(NamedTuple):
    """A tuning run's outcome: ``tree`` the evaluation config's parameter tree with the tuned
    values written in (what was evaluated and exported) and ``cfg`` that config (resolved);
    ``params`` the tuned keys' values; ``raw`` the raw config with them written in (a config
    file's worth, for the user); the tuned.json document, the history, the best validation
    loss, the node count, a structure search's per-count results and the raw config evaluated
    before tuning."""

    params: dict[str, np.ndarray]  # resolved key -> tuned value
    raw: dict  # the raw config with the tuned gains applied
    gains: dict  # the tuned.json document
    history: list[dict]
    best_val: float
    nodes: int | None
    structure: list[dict] | None = None  # a structure search: each node count's result
    before_raw: dict | None = None  # the raw config evaluated before tuning
    tree: object = None  # ScenarioParams: the evaluation config's tree, tuned
    cfg: dict | None = None  # the evaluation config (resolved) the tree is of


def tune_config(
    raw: dict,
    spec: TuneSpec,
    out: Path | None = None,
    resume: bool = False,
    progress=print,
    on_step=None,
    keep=None,
    programs: Programs | None = None,
    threads: int | None = None,
) -> TuneResult:
    """Tune what ``[tune]`` says (checkpoints in ``out``), evaluate before and after on the
    scenario sets, and build the tuned.json document; the files are the app's
    (``ara_jax.app.tune.tune``).

    ``on_step(step)``, if given, is called after each optimiser step (and its checkpoint, when
    one is due), as brax's ``progress_fn``: an exception it raises stops the run there, with
    the checkpoint on disk for ``resume``. ``keep``: :func:`~ara_jax.tune.tune.optimise`'s (an
    interrupt handler's way to the checkpoint of the last finished step). ``programs``: the
    compiled programs to build into and reuse (:class:`~ara_jax.tune.tune.Programs`; a fresh
    one by default, dropped with the run): runs of one configuration that share one (a run and
    its resumption in one process) trace and compile once. ``threads``: host threads running
    the pieces of each batch (a new ``programs``'s; default one per CPU this process may use)
    and the evaluations' sweeps; the results do not depend on it."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    programs = Programs(threads) if programs is None else programs  # this run's problems share it
    threads = programs.threads
    baseline = None
    if spec.aggregate == "regret":  # the baseline's losses, once for every node count
        progress("the baseline's losses on the training sets (the regret objective) ...")
        baseline = baseline_losses(raw, spec)
    opt = dict(out=out, resume=resume, progress=progress, on_step=on_step, programs=programs,
               keep=keep)  # fmt: skip
    if spec.nodes:
        setup, (theta, history, best_val), timing, structure = _search(raw, spec, baseline, opt)
    else:
        method, run = method_of(spec)
        setup = make_problem(raw, spec, baseline=baseline)
        ((theta, history, best_val),), timing = optimise([setup.problem], method, run, **opt)
        structure = []
    timing["programs_built"] = programs.built
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0

    # The tuned values are written into the evaluation config's tree (its sign, horizon and
    # node count): what is evaluated and exported. No raw dict is resolved again.
    cfg_t = setup.cfg_eval
    tree = setup.problem.decode(
        {k: jnp.asarray(v) for k, v in theta.items()}, params_from_config(cfg_t)
    )
    before_raw = copy.deepcopy(raw)
    before_raw.pop("sweep", None)
    before_raw.pop("tune", None)
    cfg_before = resolve(before_raw)
    sets = ("train", "validate") + (("holdout",) if spec.holdout is not None else ())
    progress(f"evaluating before and after on the {', '.join(sets)} sets ...")
    runs = [(cfg_before, s, None) for s in sets] + [(cfg_t, s, tree) for s in sets]
    # Two at a time: each is a batch of a few scenarios, one piece on one core (on_threads).
    done = on_threads([lambda c=c, s=s, t=t: evaluate(c, getattr(spec, s), t, 1)
                       for c, s, t in runs], threads, "ara-jax-evaluate")  # fmt: skip
    metrics = {
        "before": dict(zip(sets, done[: len(sets)])),
        "after": dict(zip(sets, done[len(sets) :])),
        "loss": {
            "aggregate": spec.aggregate,
            "best_validation": best_val,
            "first_train": history[0]["train_loss"],
            "last_train": history[-1]["train_loss"],
        },
    }
    prov = _provenance(raw, spec, cfg_before, cfg_t, history, wall, cpu, threads, timing)
    prov["structure"] = structure or None
    gains = gains_from_params(tree.controller, prov, metrics, tree.flight)
    if spec.envelope is not None:
        progress(
            f"comparing with the baseline over the envelope ({spec.envelope.size} scenarios: "
            + " x ".join(f"{a.key} {a.start:g}-{a.stop:g}" for a in spec.envelope.axes)
            + ") ..."
        )
        gains["envelope"] = envelope_block(raw, spec, cfg_t, tree, threads)
    nodes = getattr(getattr(tree.controller, "rbf", None), "nodes", None)
    return TuneResult(
        config_values(setup, theta),
        tuned_raw(setup, theta),
        gains,
        history,
        best_val,
        int(round(float(nodes))) if nodes is not None else None,
        structure=structure or None,
        before_raw=before_raw,
        tree=tree,
        cfg=cfg_t,
    )


def _search(raw: dict, spec: TuneSpec, baseline, opt: dict):
    """A structure search over ``spec.nodes``: every node count tuned (as one batch, or one
    after another), the best validation loss's kept. Returns ``(setup, (theta, history, best
    validation loss), timing, structure)``, ``structure`` a row per node count."""
    method, run = method_of(spec)
    progress = opt["progress"]
    setups = [make_problem(raw, spec, nodes=n, baseline=baseline) for n in spec.nodes]
    probs = [su.problem for su in setups]
    if spec.structure_batched:
        progress(f"structure: {', '.join(map(str, spec.nodes))} nodes, tuned as one batch")
        labels = [f"n={n}" for n in spec.nodes]
        runs, timing = optimise(probs, method, run, labels=labels, **opt)
    else:
        runs = []
        for n, prob in zip(spec.nodes, probs):
            progress(f"structure: {n} nodes")
            (run_n,), timing = optimise([prob], method, run, tag=f"_n{n}", **opt)
            runs.append(run_n)
    structure = [
        {"nodes": n, "best_val_loss": bv, "train_loss": hist[-1]["train_loss"],
         "steps": len(hist)}
        for n, (_, hist, bv) in zip(spec.nodes, runs)
    ]  # fmt: skip
    i = int(np.argmin([bv for _, _, bv in runs]))  # the first of equal losses
    return setups[i], runs[i], timing, structure


def _provenance(raw, spec, cfg_before, cfg_t, history, wall, cpu, threads, timing) -> dict:
    """tuned.json's ``provenance``: the versions, the config's and the [tune] table's hashes,
    the method, the sets and what the run cost."""
    return {
        "ara_jax_version": __version__,
        "jax_version": jax.__version__,
        "config_sha256": config_hash(cfg_before, spec.train),
        "tune_sha256": tune_hash(raw),  # what --resume compares to call a run finished
        "method": spec.method,
        "precision": cfg_t["sim.precision"],
        "params": list(spec.params),
        "steps": len(history),
        "wall_s": wall,  # the optimisation (compilation included), before the evaluations
        "cpu_s": cpu,  # this process's CPU time over the same span, every thread's
        "threads": threads,
        "pieces": spec.pieces,
        "train": spec.train.to_json(),
        "validate": spec.validate.to_json(),
        "holdout": spec.holdout.to_json() if spec.holdout is not None else None,
        "timing": timing,
    }
