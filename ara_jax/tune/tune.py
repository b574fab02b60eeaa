"""Tuning the RBF structure and gains: by gradient (optax) or by CMA-ES (evosax).

Both methods minimise the same loss over the same batched scenario sets::

    L = aggregate over scenarios of [ tracking + w_tau int |tau|^2 dt + w_tv TV(tau) ]

where tracking is ``int_{loss_from}^T |e|^2 dt`` (from the settle time by default, so that the
start-up transient, which the reaching gains set, does not drown what the RBF structure does) or
``int_0^T t |e|^2 dt`` (``loss_weighting = "time"``, ITSE); the aggregate is the mean, the worst
case or the CVaR (the mean of the worst ``cvar_alpha`` fraction, :func:`aggregate`). A diverged
scenario costs ``divergence_penalty (1 + (T - t_div) / T)`` plus its tracking term up to its last
good state, which keeps a gradient. Training runs on
``[tune.train]`` with the smooth ``train_sign``; early stopping watches the same loss on
``[tune.validate]``; the before/after metrics use the controller's own sign and the full
``sim.t_final``. Gradients: forward mode (one tangent per parameter) for few parameters; reverse
mode through the discrete adjoint of the fixed-step loop (:func:`simulate_batch` with
``DiscreteAdjoint()``: about ``2 sqrt(steps)`` states of memory, where JAX's transpose of the
loop kept every step's residuals, 608 MiB for the shipped study's 16 scenarios of 3 s).
"""

from __future__ import annotations

import copy
import io
import json
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .._errors import ConfigError
from ..batch.run import base_numeric, chunk_numeric, run_sweep
from ..batch.spec import SweepSpec, axis_targets, config_hash
from ..config.build import build_scenario
from ..config.gains import gains_from_config, write_gains
from ..config.load import config_dtype
from ..config.schema import resolve, sim_settings
from ..io.files import atomic_write_bytes, mark_out_dir, save_figure, write_csv
from ..sim.simulate import AbstractAdjoint, DiscreteAdjoint, simulate_batch
from .spec import TuneSpec

__all__ = ["TuneProblem", "TuneResult", "tune", "evaluate", "aggregate"]

NETS = ("M", "C", "G")


class TuneResult(NamedTuple):
    params: dict[str, np.ndarray]
    raw: dict  # the raw config with the tuned gains applied
    gains: dict  # the tuned.json document
    history: list[dict]
    best_val: float
    nodes: int | None


# --------------------------------------------------------------------------- the problem
class TuneProblem:
    """The loss as a function of the unconstrained parameters ``theta`` (dict of arrays)."""

    def __init__(self, raw: dict, spec: TuneSpec, nodes: int | None = None):
        self.spec = spec
        self.raw_eval = copy.deepcopy(raw)
        self.raw_eval.pop("sweep", None)
        self.raw_eval.pop("tune", None)
        if nodes is not None:
            self.raw_eval = _with_nodes(self.raw_eval, nodes, max(spec.nodes or [nodes]))
        self.cfg_eval = resolve(self.raw_eval)
        train_raw = copy.deepcopy(self.raw_eval)
        c = train_raw.setdefault("controller", {})
        c["sign"], c["sign_width"] = spec.train_sign, spec.train_sign_width
        sim = train_raw.setdefault("sim", {})
        sim["t_final"] = spec.t_final
        sim["save_dt"] = spec.t_final
        self.loss_from = spec.loss_start(self.cfg_eval["sim.settle_time"])
        sim["settle_time"] = self.loss_from
        self.cfg_train = resolve(train_raw)
        self.dtype = config_dtype(self.cfg_train)
        self.settings = sim_settings(self.cfg_train)
        self.theta0 = self._init_theta()
        self.batches = {
            name: self._batch(getattr(spec, name), f"tune.{name}") for name in ("train", "validate")
        }

    # --- parameters
    def _init_theta(self) -> dict[str, np.ndarray]:
        cfg, th = self.cfg_train, {}
        for k in self.spec.params:
            if k == "controller.rbf.width":
                th[k] = np.log(np.mean([np.mean(cfg[f"controller.rbf.width_{n}"]) for n in NETS]))
            elif k == "controller.rbf.centre_scale":
                th[k] = np.asarray(0.0)
            elif k.startswith("controller.rbf.width_"):
                th[k] = np.log(np.asarray(cfg[k], float))
            elif k.startswith("controller.rbf.gamma_"):
                th[k] = np.log(np.mean(np.asarray(cfg[k], float)))
            elif k.startswith("controller.rbf.centres_"):
                c = np.asarray(cfg[k], float)
                if self.spec.centres == "ordered":
                    gaps = np.diff(c, axis=1)
                    if np.any(gaps <= 0):
                        raise ConfigError(f"tune.centres: 'ordered' needs increasing {k}")
                    th[k] = np.concatenate([c[:, :1], np.log(gaps)], axis=1)
                else:
                    th[k] = c
            else:
                th[k] = np.log(np.asarray(cfg[k], float))
        return {k: np.asarray(v, float) for k, v in th.items()}

    def decode(self, theta, numeric=None) -> dict[str, Any]:
        """Numeric config values (resolved keys) for the parameters ``theta``.

        ``numeric``: one scenario's numeric config (traced), which the loss passes so that the
        values a parameter scales (the centres, for ``centre_scale``) come from the problem's
        own scenario set, never from constants baked into a program shared by node counts;
        without it, from this problem's resolved config."""
        cfg, out = self.cfg_train, {}
        for k, v in theta.items():
            if k == "controller.rbf.width":
                for n in NETS:
                    key = f"controller.rbf.width_{n}"
                    out[key] = jnp.exp(v) * jnp.ones(np.shape(cfg[key]))
            elif k == "controller.rbf.centre_scale":
                for n in NETS:
                    key = f"controller.rbf.centres_{n}"
                    base = numeric[key] if numeric is not None else jnp.asarray(cfg[key])
                    out[key] = jnp.exp(v) * base
            elif k.startswith("controller.rbf.gamma_"):
                out[k] = jnp.exp(v) * jnp.ones(2)
            elif k.startswith("controller.rbf.centres_"):
                if self.spec.centres == "ordered":
                    out[k] = jnp.concatenate(
                        [v[:, :1], v[:, :1] + jnp.cumsum(jnp.exp(v[:, 1:]), axis=1)], axis=1
                    )
                else:
                    out[k] = v
            else:
                out[k] = jnp.exp(v)
        return out

    def config_values(self, theta) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, float) for k, v in self.decode(theta).items()}

    # --- scenario sets
    def _batch(self, sspec: SweepSpec, table: str):
        targets = [axis_targets(a.key, self.cfg_train, table) for a in sspec.axes]
        static, base = base_numeric(self.cfg_train, targets)
        num = chunk_numeric(base, targets, sspec.values())
        return static, {k: jnp.asarray(v, self.dtype) for k, v in num.items()}

    def loss_fn(self, adjoint: AbstractAdjoint | None = None):
        """``loss(theta, numeric_batch)``: the mean loss over a batch (pure, jittable).

        ``adjoint``: how reverse mode differentiates the loop (:func:`simulate_batch`).
        """
        static = self.batches["train"][0]
        spec, settings, dtype = self.spec, self.settings, self.dtype
        T = settings.t_final
        decode = self.decode

        def per_scenario(m):
            if spec.loss_weighting == "time":
                track = jnp.sum(m.te2_integral)
            else:
                track = jnp.sum(m.e2_settled_integral)
            tau2 = jnp.sum(m.rms_torque**2) * T
            tv = jnp.sum(m.torque_variation) * T
            L = jnp.nan_to_num(track + spec.weight_torque * tau2 + spec.weight_variation * tv)
            early = (T - jnp.nan_to_num(m.t_diverged, nan=T)) / T
            L_div = spec.divergence_penalty * (1.0 + early) + jnp.nan_to_num(track)
            return jnp.where(m.diverged, L_div, L)

        def loss(theta, numeric):
            over = jax.vmap(lambda n: decode(theta, n))(numeric)  # (B, ...) each
            batch = dict(numeric)
            for k, v in over.items():
                batch[k] = jnp.asarray(v, dtype)
            scenarios = jax.vmap(lambda n: build_scenario({**static, **n}, dtype))(batch)
            losses = jax.vmap(per_scenario)(simulate_batch(scenarios, settings, adjoint))
            return aggregate(losses, spec.aggregate, spec.cvar_alpha)

        return loss


def aggregate(losses, kind: str = "mean", alpha: float = 0.25):
    """One number from per-scenario losses (B,): their mean, their maximum, or their CVaR.

    CVaR at ``alpha``: the mean of the worst ``m = alpha B`` scenarios, the ``floor(m) + 1``-th
    worst counted with the weight ``m - floor(m)`` (so it moves continuously with alpha); when
    ``m <= 1`` that is the worst scenario alone, so on a small set CVaR is the maximum. alpha = 1
    is the mean. Gradients flow to the scenarios counted, as they do for the maximum."""
    if kind == "mean":
        return jnp.mean(losses)
    if kind == "max":
        return jnp.max(losses)
    if kind != "cvar":
        raise ValueError(f"tune.aggregate: expected mean, max or cvar, got {kind!r}")
    B = losses.shape[0]
    m = max(alpha * B, 1.0)
    k = int(np.floor(m + 1e-9))
    worst = jnp.sort(losses)[::-1]
    total = jnp.sum(worst[:k])
    if k < B:
        total = total + (m - k) * worst[k]
    return total / m


def _with_nodes(raw: dict, n: int, n_max: int) -> dict:
    """The raw config with ``n`` active nodes out of ``n_max``: centres spread evenly over the
    configured range (padding nodes repeat the last centre and are masked off)."""
    raw = copy.deepcopy(raw)
    cfg = resolve(raw)
    rbf = raw.setdefault("controller", {}).setdefault("rbf", {})
    for net in NETS:
        c = np.asarray(cfg[f"controller.rbf.centres_{net}"], float)
        lo, hi = c.min(axis=1), c.max(axis=1)
        grid = np.linspace(lo, hi, n, axis=1) if n > 1 else ((lo + hi) / 2)[:, None]
        pad = np.repeat(grid[:, -1:], n_max - n, axis=1)
        rbf[f"centres_{net}"] = np.concatenate([grid, pad], axis=1).tolist()
        w = np.asarray(cfg[f"controller.rbf.width_{net}"], float)
        rbf[f"width_{net}"] = float(np.mean(w))
    rbf.pop("centres", None)
    rbf.pop("width", None)
    rbf["nodes"] = n
    return raw


# --------------------------------------------------------------------------- evaluation
def evaluate(raw: dict, sspec: SweepSpec) -> dict:
    """Metrics of a config over a scenario set, with its own sign and ``sim.t_final``."""
    cfg = resolve(raw)
    res = run_sweep(cfg, sspec, None, progress=False)
    ok = np.asarray([s == "ok" for s in res.status])
    e = res.metrics["rms_error_settled"]

    def per_joint(x, fn):
        return [float(v) for v in fn(x[ok], axis=0)] if ok.any() else None

    return {
        "scenarios": int(len(ok)),
        "diverged": int((~ok).sum()),
        "rms_error_settled_median": per_joint(e, np.median),
        "rms_error_settled_p95": per_joint(e, lambda x, axis: np.percentile(x, 95, axis=axis)),
        "rms_error_settled_worst": per_joint(e, np.max),
        "torque_variation_median": per_joint(res.metrics["torque_variation"], np.median),
        "max_abs_torque_worst": per_joint(res.metrics["max_abs_torque"], np.max),
        "saturation_fraction_mean": per_joint(res.metrics["saturation_fraction"], np.mean),
        "rms_error_settled_mean": float(np.mean(e[ok])) if ok.any() else None,
        "rms_error_settled_max": float(np.max(e[ok])) if ok.any() else None,
        "rms_torque_mean": float(np.mean(res.metrics["rms_torque"][ok])) if ok.any() else None,
        "torque_variation_mean": float(np.mean(res.metrics["torque_variation"][ok]))
        if ok.any()
        else None,
    }


def _tuned_raw(problem: TuneProblem, theta) -> dict:
    """The evaluation config with the tuned values written in as explicit keys."""
    raw = copy.deepcopy(problem.raw_eval)
    vals = problem.config_values(theta)
    ctrl = raw.setdefault("controller", {})
    rbf = (
        ctrl.setdefault("rbf", {})
        if problem.cfg_eval["controller.kind"] == "adaptive_rbf"
        else None
    )
    cfg = problem.cfg_eval
    if rbf is not None:
        for net in NETS:  # write every network explicitly, so the JSON export is complete
            rbf[f"centres_{net}"] = np.asarray(cfg[f"controller.rbf.centres_{net}"]).tolist()
            rbf[f"width_{net}"] = np.asarray(cfg[f"controller.rbf.width_{net}"]).tolist()
            rbf[f"gamma_{net}"] = np.asarray(cfg[f"controller.rbf.gamma_{net}"]).tolist()
        rbf.pop("centres", None)
        rbf.pop("width", None)
    for k, v in vals.items():
        name = k.split(".")[-1]
        if k.startswith("controller.rbf."):
            rbf[name] = v.tolist()
        else:
            ctrl[name] = v.tolist()
    return raw


# --------------------------------------------------------------------------- optimisers
def _optimizer(spec: TuneSpec):
    import optax

    lr = spec.learning_rate
    if spec.schedule == "cosine":
        lr = optax.cosine_decay_schedule(spec.learning_rate, spec.steps)
    elif spec.schedule == "exponential":
        lr = optax.exponential_decay(spec.learning_rate, spec.steps, 0.1)
    opt = getattr(optax, spec.optimizer)(learning_rate=lr)
    if spec.clip_norm > 0:
        opt = optax.chain(optax.clip_by_global_norm(spec.clip_norm), opt)
    return opt


class Programs:
    """The tuner's compiled programs of one run (``tune`` makes one and hands it down): problems
    of one structure share an entry, so a structure search builds one program for every node
    count; ``built`` counts the entries made. Nothing is kept between runs in the process (JAX's
    persistent compilation cache reuses their compilation)."""

    def __init__(self):
        self.entries: dict = {}

    @property
    def built(self) -> int:
        return len(self.entries)


def _compiled(problem: TuneProblem, stacked: int | None = None, programs: Programs | None = None):
    """Jitted ``(loss, value_and_grad, population loss)``, shared through ``programs`` by
    problems of one structure (node counts differ only in traced masks and values).

    ``stacked = K``: the three take a leading axis over K problems (the parameters and scenario
    sets of K node counts, evaluated as one batch); the population loss then maps
    ``(K, P, ...)`` parameters to ``(K, P)`` losses.
    """
    programs = programs if programs is not None else Programs()
    static = problem.batches["train"][0]
    mode = gradient_mode(problem, stacked or 1)
    key = (
        repr(sorted((k, repr(v)) for k, v in static.items())),
        tuple((k, np.shape(v)) for k, v in sorted(problem.theta0.items())),
        problem.dtype,
        problem.settings,
        problem.spec.params,
        problem.spec.centres,
        problem.spec.weight_torque,
        problem.spec.weight_variation,
        problem.spec.divergence_penalty,
        mode,
    )
    if key not in programs.entries:
        loss = problem.loss_fn()
        if mode == "forward":
            vg = forward_value_and_grad(loss)
        else:
            vg = jax.value_and_grad(problem.loss_fn(DiscreteAdjoint()))
        raw = (loss, vg, jax.vmap(loss, in_axes=(0, None)))
        programs.entries[key] = {"raw": raw, "one": tuple(jax.jit(f) for f in raw), "stacked": {}}
    entry = programs.entries[key]
    if stacked is None:
        return entry["one"]
    if stacked == 1:
        return tuple(_lift(f, (0, 0), 1, j) for f, j in zip(entry["raw"], entry["one"]))
    if stacked not in entry["stacked"]:
        entry["stacked"][stacked] = tuple(_lift(f, (0, 0), stacked) for f in entry["raw"])
    return entry["stacked"][stacked]


def _lift(fn, in_axes, k: int, jitted=None):
    """``fn`` over a leading axis of ``k`` problems (``in_axes`` as for ``jax.vmap``): jitted
    ``vmap`` for ``k > 1``; for ``k = 1``, ``fn`` itself (``jitted``, or jitted here) on the
    arguments without that axis, its outputs given it back. One program without the batch axis
    compiles faster (14 s against 19 s for the shipped study's reverse-mode gradient) and
    keeps a plain run's arithmetic exactly as it was."""
    if k > 1:
        return jax.jit(jax.vmap(fn, in_axes=in_axes))
    jf = jitted or jax.jit(fn)

    def one(*args):
        args = [
            a if ax is None else jax.tree_util.tree_map(lambda x: x[0], a)
            for a, ax in zip(args, in_axes)
        ]
        return jax.tree_util.tree_map(lambda x: x[None], jf(*args))

    return one


# Measured crossovers (experiments/gradient_cost.py, 2-core CPU, docs/tuning.md): forward mode
# costs about 1 + 0.75 k forward passes for k parameters on 16 scenarios and 1 + 1.9 k on 256;
# the discrete adjoint 11x and 5.3x whatever k. So forward mode up to 12 parameters on small
# training sets, up to 2 on large ones.
def forward_value_and_grad(loss):
    """``(value, gradient)`` of ``loss(theta, numeric)`` by forward mode: one tangent per scalar
    parameter, batched, with the primal computed once. Cheaper than reverse mode for few
    parameters on small batches (measured: 4.7x against 11x a forward pass for 5 parameters,
    docs/tuning.md)."""

    def vg(theta, numeric):
        flat, unravel = ravel_pytree(theta)
        f = lambda x: loss(unravel(x), numeric)  # noqa: E731
        basis = jnp.eye(flat.size, dtype=flat.dtype)
        val, jac = jax.vmap(lambda v: jax.jvp(f, (flat,), (v,)), out_axes=(None, 0))(basis)
        return val, unravel(jac)

    return vg


FORWARD_MAX_PARAMS = {"small": 12, "large": 2}
SMALL_BATCH = 64


def gradient_mode(problem: TuneProblem, n_stacked: int = 1) -> str:
    """'forward' or 'reverse': the spec's choice, or by the number of scalar parameters and the
    number of scenarios evaluated together (the training set times ``n_stacked`` node counts
    batched; the measured crossovers above)."""
    if problem.spec.gradient != "auto":
        return problem.spec.gradient
    n = sum(int(np.size(v)) for v in problem.theta0.values())
    b = n_stacked * int(next(iter(problem.batches["train"][1].values())).shape[0])
    limit = FORWARD_MAX_PARAMS["small" if b <= SMALL_BATCH else "large"]
    return "forward" if n <= limit else "reverse"


def _save_ckpt(path: Path, state: dict) -> None:
    buf = io.BytesIO()
    arrays = {k: np.asarray(v) for k, v in state.items() if k != "meta"}
    arrays["meta"] = np.frombuffer(json.dumps(state["meta"]).encode(), dtype=np.uint8)
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _load_ckpt(path: Path) -> dict:
    with np.load(path) as z:
        out = {k: z[k] for k in z.files}
    out["meta"] = json.loads(bytes(out["meta"]).decode())
    return out


def _stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


def _run_method(
    problems: list[TuneProblem],
    out: Path | None,
    resume: bool,
    progress,
    tag: str = "",
    labels: list[str] | None = None,
    on_step=None,
    programs: Programs | None = None,
):
    """Optimise ``K = len(problems)`` problems of one structure as one batch: K = 1 for a plain
    run, one per node count for a structure search. Each problem keeps its own parameters,
    optimiser state, validation history and early stopping (a stopped problem is no longer
    recorded; the batch goes on while any is active); their losses and gradients are one
    vmapped program over K x (scenarios), which on small training sets costs little more than
    one (docs/tuning.md). Each result is the problem's own run, as if tuned alone: to rounding
    for the gradient; CMA-ES samples from the same seed, equal in float64, while in float32 the
    populations drift apart once the covariance adapts (tests, docs/tuning.md).

    Returns ``([(best theta, history, best validation loss)] per problem, timing dict)``.
    """
    spec, first, K = problems[0].spec, problems[0], len(problems)
    labels = labels or [""] * K
    static = {
        repr(sorted((k, repr(v)) for k, v in p.batches["train"][0].items())) for p in problems
    }
    if len(static) != 1:  # node counts differ only in numeric masks; anything else is a bug
        raise RuntimeError("tune: problems batched together must share their structure")
    loss_j, vg_j, pop_j = _compiled(first, stacked=K, programs=programs)
    train = _stack([p.batches["train"][1] for p in problems])
    val = _stack([p.batches["validate"][1] for p in problems])
    theta0s = [{k: jnp.asarray(v, first.dtype) for k, v in p.theta0.items()} for p in problems]
    theta0 = _stack(theta0s)
    unravel = ravel_pytree(theta0s[0])[1]
    ravel_k = jax.vmap(lambda t: ravel_pytree(t)[0])
    unravel_k = jax.vmap(unravel)
    flat0 = ravel_k(theta0)  # (K, P)
    ckpt_path = out / f"checkpoint{tag}.npz" if out is not None else None
    if out is not None:
        mark_out_dir(out)
    h = "".join(
        config_hash(p.cfg_train, spec.train) + config_hash(p.cfg_eval, spec.validate)
        for p in problems
    )
    timing: dict[str, Any] = {"problems_batched": K}

    def clock(fn):
        """(first call, second call) wall times: compile plus run, then run."""
        out = []
        for _ in range(2):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(theta0, train))
            out.append(time.perf_counter() - t0)
        return out

    progress(f"compiling the loss ({first.settings.n_steps} steps a scenario) ...")
    timing["compile_forward_s"], timing["forward_s"] = clock(loss_j)

    histories: list[list[dict]] = [[] for _ in range(K)]
    start = 0
    best_val = np.full(K, np.inf)
    best_flat = np.array(flat0)  # a writable copy
    bad = np.zeros(K, int)
    active = np.ones(K, bool)
    if spec.method == "gradient":
        opt = _optimizer(spec)
        opt_state = jax.vmap(opt.init)(theta0)
        update = jax.vmap(opt.update) if K > 1 else _lift(opt.update, (0, 0, 0), 1, opt.update)
        progress(f"compiling its gradient ({gradient_mode(first, K)} mode) ...")
        timing["compile_gradient_s"], timing["gradient_s"] = clock(vg_j)
        timing["gradient_over_forward"] = timing["gradient_s"] / timing["forward_s"]
        timing["gradient_mode"] = gradient_mode(first, K)
        timing["n_params"] = int(flat0.shape[1])
        state_leaves, state_def = jax.tree_util.tree_flatten(opt_state)
        theta = theta0
    else:
        try:
            from evosax.algorithms import CMA_ES
        except ImportError:
            raise ConfigError(
                "tune.method: 'cmaes' needs evosax; install it with: pip install 'ara-jax[es]'"
            ) from None
        es = CMA_ES(population_size=spec.population, solution=flat0[0])
        es_params = es.default_params.replace(std_init=spec.sigma)
        key = jax.random.key(spec.seed)  # one stream for all problems: each as if tuned alone
        key, k0 = jax.random.split(key)
        es_state = jax.vmap(es.init, in_axes=(None, 0, None))(k0, flat0, es_params)
        state_leaves, state_def = jax.tree_util.tree_flatten(es_state)
        ask = _lift(es.ask, (None, 0, None), K)
        tell = _lift(es.tell, (None, 0, 0, 0, None), K)
        unravel_pop = jax.vmap(unravel_k)

    if resume and ckpt_path is not None and ckpt_path.exists():
        ck = _load_ckpt(ckpt_path)
        if ck["meta"]["hash"] != h:
            raise ConfigError(
                f"tune: {ckpt_path} is from a different config; use another --out or delete it"
            )
        meta = ck["meta"]
        if "histories" not in meta:
            raise ConfigError(
                f"tune: {ckpt_path} was written by an older ara-jax; delete it or use another --out"
            )
        start, histories = int(meta["step"]), meta["histories"]
        best_val, bad = np.asarray(meta["best_val"], float), np.asarray(meta["bad"], int)
        active, best_flat = np.asarray(meta["active"], bool), np.array(ck["best_flat"])
        leaves = [jnp.asarray(ck[f"s{i}"]) for i in range(len(state_leaves))]
        if spec.method == "gradient":
            opt_state = jax.tree_util.tree_unflatten(state_def, leaves)
            theta = unravel_k(jnp.asarray(ck["flat"]))
        else:
            es_state = jax.tree_util.tree_unflatten(state_def, leaves)
            key = jax.random.wrap_key_data(jnp.asarray(ck["key"]))
        progress(f"resumed from step {start}")

    grad = spec.method == "gradient"
    last = [hist[-1]["wall_s"] for hist in histories if hist]
    t_start = time.perf_counter() - (max(last) if last else 0.0)
    for step in range(start, spec.steps):
        if not active.any():
            break
        if grad:
            loss, g = vg_j(theta, train)
            sq = [jnp.sum(x**2, axis=tuple(range(1, x.ndim))) for x in jax.tree_util.tree_leaves(g)]
            gnorm = np.asarray(jnp.sqrt(sum(sq)), float)
            updates, opt_state = update(g, opt_state, theta)
            theta = jax.tree_util.tree_map(lambda a, b: a + b, theta, updates)
            cand = theta
        else:
            key, ka, kt = jax.random.split(key, 3)
            pop, es_state = ask(ka, es_state, es_params)
            fit = pop_j(unravel_pop(pop), train)  # (K, population)
            es_state, _ = tell(kt, pop, fit, es_state, es_params)
            loss = jnp.min(fit, axis=1)
            gnorm = np.full(K, np.nan)
            cand = unravel_k(es_state.mean)
        loss = np.asarray(loss, float)
        vloss = np.asarray(loss_j(cand, val), float)
        flat_c = np.asarray(ravel_k(cand))
        wall = time.perf_counter() - t_start
        stopped = []
        for k in np.flatnonzero(active):
            if vloss[k] < best_val[k]:
                best_val[k], best_flat[k], bad[k] = vloss[k], flat_c[k], 0
            else:
                bad[k] += 1
            histories[k].append(
                {
                    "step": step + 1,
                    "train_loss": float(loss[k]),
                    "val_loss": float(vloss[k]),
                    "grad_norm": float(gnorm[k]),
                    "wall_s": wall,
                }
            )
            if spec.patience > 0 and bad[k] >= spec.patience:
                stopped.append(k)
        if K == 1:
            progress(
                f"{tag.strip('_') + ' ' if tag else ''}step {step + 1}/{spec.steps}  "
                f"train {loss[0]:.6g}  val {vloss[0]:.6g}"
                + (f"  |grad| {gnorm[0]:.3g}" if grad else "")
            )
        else:
            progress(
                f"step {step + 1}/{spec.steps}  val "
                + "  ".join(f"{labels[k]} {vloss[k]:.4g}" for k in np.flatnonzero(active))
            )
        for k in stopped:
            active[k] = False
            progress(
                f"{labels[k] + ': ' if labels[k] else ''}early stop: validation loss did not "
                f"improve for {spec.patience} steps"
            )
        if ckpt_path is not None and (
            (step + 1) % spec.checkpoint_every == 0 or stopped or step + 1 == spec.steps
        ):
            if grad:
                leaves, flat_now, extra = jax.tree_util.tree_leaves(opt_state), ravel_k(theta), {}
            else:
                leaves, flat_now = jax.tree_util.tree_leaves(es_state), es_state.mean
                extra = {"key": np.asarray(jax.random.key_data(key))}
            st = {f"s{i}": x for i, x in enumerate(leaves)}
            st.update(flat=np.asarray(flat_now), best_flat=best_flat, **extra)
            st["meta"] = {
                "hash": h,
                "step": step + 1,
                "histories": histories,
                "best_val": best_val.tolist(),
                "bad": bad.tolist(),
                "active": active.tolist(),
            }
            _save_ckpt(ckpt_path, st)
        if on_step is not None:
            on_step(step + 1)
    results = [
        (
            {k: np.asarray(v) for k, v in unravel(jnp.asarray(best_flat[i])).items()},
            histories[i],
            float(best_val[i]),
        )
        for i in range(K)
    ]
    return results, timing


# --------------------------------------------------------------------------- the command
def tune(
    raw: dict,
    spec: TuneSpec,
    out: Path | None = None,
    resume: bool = False,
    progress=print,
    on_step=None,
) -> TuneResult:
    """Tune; with ``out`` write tuned.json, history.csv, tuning.png and the before/after plot.

    ``on_step(step)``, if given, is called after each optimiser step (and its checkpoint, when
    one is due), as brax's ``progress_fn``: an exception it raises stops the run there, with
    the checkpoint on disk for ``resume``."""
    from .._version import __version__

    t0 = time.perf_counter()
    structure = []
    programs = Programs()  # shared by this run's problems, dropped with it
    if spec.nodes:
        probs = [TuneProblem(raw, spec, nodes=n) for n in spec.nodes]
        if spec.structure_batched:
            progress(f"structure: {', '.join(map(str, spec.nodes))} nodes, tuned as one batch")
            labels = [f"n={n}" for n in spec.nodes]
            runs, timing = _run_method(
                probs, out, resume, progress, labels=labels, on_step=on_step, programs=programs
            )
        else:
            runs = []
            for n, prob in zip(spec.nodes, probs):
                progress(f"structure: {n} nodes")
                (run_n,), timing = _run_method(
                    [prob], out, resume, progress, tag=f"_n{n}", on_step=on_step, programs=programs
                )
                runs.append(run_n)
        for n, (_, hist, bv) in zip(spec.nodes, runs):
            structure.append(
                {
                    "nodes": n,
                    "best_val_loss": bv,
                    "train_loss": hist[-1]["train_loss"],
                    "steps": len(hist),
                }
            )
        i = int(np.argmin([bv for _, _, bv in runs]))  # the first of equal losses
        prob, (theta, history, best_val) = probs[i], runs[i]
    else:
        prob = TuneProblem(raw, spec)
        ((theta, history, best_val),), timing = _run_method(
            [prob], out, resume, progress, on_step=on_step, programs=programs
        )
    timing["programs_built"] = programs.built
    wall = time.perf_counter() - t0

    tuned_raw = _tuned_raw(prob, theta)
    before_raw = copy.deepcopy(raw)
    before_raw.pop("sweep", None)
    before_raw.pop("tune", None)
    sets = ("train", "validate") + (("holdout",) if spec.holdout is not None else ())
    progress(f"evaluating before and after on the {', '.join(sets)} sets ...")
    metrics = {
        "before": {s: evaluate(before_raw, getattr(spec, s)) for s in sets},
        "after": {s: evaluate(tuned_raw, getattr(spec, s)) for s in sets},
        "loss": {
            "best_validation": best_val,
            "first_train": history[0]["train_loss"],
            "last_train": history[-1]["train_loss"],
        },
    }
    cfg_t = resolve(tuned_raw)
    prov = {
        "ara_jax_version": __version__,
        "jax_version": jax.__version__,
        "config_sha256": config_hash(resolve(before_raw), spec.train),
        "method": spec.method,
        "precision": cfg_t["sim.precision"],
        "params": list(spec.params),
        "steps": len(history),
        "wall_s": wall,
        "train": spec.train.to_json(),
        "validate": spec.validate.to_json(),
        "holdout": spec.holdout.to_json() if spec.holdout is not None else None,
        "timing": timing,
        "structure": structure or None,
    }
    gains = gains_from_config(cfg_t, prov, metrics)
    res = TuneResult(
        prob.config_values(theta),
        tuned_raw,
        gains,
        history,
        best_val,
        int(cfg_t["controller.rbf.nodes"]) if cfg_t.get("controller.rbf.nodes") else None,
    )
    if out is not None:
        _write_outputs(Path(out), res, spec, structure, before_raw, tuned_raw)
    return res


def _write_outputs(out: Path, res: TuneResult, spec: TuneSpec, structure, before_raw, tuned_raw):
    import matplotlib.pyplot as plt

    from ..app.figures import plot_errors
    from ..config.load import run

    write_gains(out / "tuned.json", res.gains)
    keys = ["step", "train_loss", "val_loss", "grad_norm", "wall_s"]
    write_csv(out / "history.csv", keys, [[h[k] for k in keys] for h in res.history])
    fig, ax = plt.subplots(figsize=(8, 4.5))
    steps = [h["step"] for h in res.history]
    ax.semilogy(steps, [h["train_loss"] for h in res.history], label="train")
    ax.semilogy(steps, [h["val_loss"] for h in res.history], label="validation")
    ax.set_xlabel("step" if spec.method == "gradient" else "generation")
    ax.set_ylabel("loss (rad^2 s, plus the weighted torque terms)")
    ax.set_title(f"Tuning ({spec.method}): loss")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, out / "tuning.png")
    if structure:
        write_csv(
            out / "structure.csv",
            ["nodes", "best_val_loss", "train_loss", "steps"],
            [[s["nodes"], s["best_val_loss"], s["train_loss"], s["steps"]] for s in structure],
        )
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot([s["nodes"] for s in structure], [s["best_val_loss"] for s in structure], "o-")
        ax.set_xlabel("RBF nodes")
        ax.set_ylabel("best validation loss")
        ax.grid(alpha=0.3)
        save_figure(fig, out / "structure.png")
    # Before/after tracking on the first validation scenario.
    from ..config.schema import apply_override

    v0 = spec.validate.values()[0]
    trs = {}
    for label, r in (("paper settings", before_raw), ("tuned", tuned_raw)):
        for a, x in zip(spec.validate.axes, v0):
            r = apply_override(r, a.key, float(x))
        trs[label] = run(resolve(r)).trajectory
    from ..config.schema import key_unit

    where = ", ".join(
        f"{a.key} = {x:.4g}{' ' + key_unit(a.key) if key_unit(a.key) else ''}"
        for a, x in zip(spec.validate.axes, v0)
    )
    fig = plot_errors(
        trs,
        f"Validation scenario 0: tracking error before and after tuning\n({where})",
        settle_time=float(resolve(before_raw)["sim.settle_time"]),
    )
    save_figure(fig, out / "before_after.png")
