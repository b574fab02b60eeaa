"""``[tune]`` made into the tuner's typed problems (:func:`make_problem`): the tuned parameters
on the scenario tree, the scenario sets as batched trees, the baseline's losses for the regret
objective, the method; and back from the tuned values to config keys (:func:`tuned_raw`)."""

from __future__ import annotations

import copy
import hashlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import AraError, ConfigError, Problems
from ..control.adaptive_rbf import RBF_INPUTS
from ..control.mlp import net_slices
from ..sim.params import (
    RBF_NETS,
    ScenarioParams,
    apply_axes,
)
from ..tune.params import (
    AbstractParam,
    CentresParam,
    LogParam,
    LogScaleParam,
    SharedLogParam,
    WeightsParam,
)
from ..tune.tune import (
    GRADIENT_MODES,
    AbstractMethod,
    CMAESMethod,
    GradientMethod,
    LossSpec,
    RunSpec,
    Scored,
    TuneProblem,
)
from .build import accessor, params_from_config
from .free import config_loop
from .schema import belongs, resolve, sim_settings
from .sweep import (
    SweepSpec,
    check_p_axes,
    config_hash,
    sweep_axes,
    sweep_base,
)
from .tune_spec import _TUNABLE, TuneSpec, parse_tune

__all__ = [
    "TuneSetup",
    "check_tune",
    "make_problem",
    "tuned_params",
    "method_of",
    "config_values",
    "tuned_raw",
    "with_nodes",
    "baseline_raw",
    "baseline_losses",
    "scenario_set",
]


def check_tune(raw: dict) -> tuple[dict, TuneSpec]:
    """Every check ``ara-jax tune`` makes of a raw config before it computes anything (and
    ``ara-jax validate`` of a file with a ``[tune]``): the config resolves; ``[tune]`` and its
    scenario sets parse against it (axes that exist, values in range, a lumped ``plant.p``
    kept physical); the tuned keys can be parametrised from their values. Returns
    ``(resolved config, spec)``; raises one ConfigError listing every problem found."""
    collect = Problems()
    cfg = collect(resolve, raw)
    spec = collect(parse_tune, raw, cfg)
    if cfg is not None and spec is not None:
        for name in ("train", "validate", "holdout", "envelope"):
            sset = getattr(spec, name)
            if sset is not None:
                collect(check_p_axes, cfg, sset, sset.values(), f"tune.{name}")
        collect(tuned_params, spec, cfg)
        if spec.baseline is not None:
            collect(_baseline_doc, spec, cfg)
    collect.raise_any()
    return cfg, spec


# --------------------------------------------------------------------------- to the typed problem
def _keys_of(name: str) -> tuple[str, ...]:
    """The resolved keys a tuned parameter sets (a shared width and the centre scale: every
    network's; a learned basis's weights, all or one network's: the flat weights)."""
    if belongs(name, "controller.mlp"):
        return ("controller.mlp.weights",)
    if name == "controller.rbf.width":
        return tuple(f"controller.rbf.width_{n}" for n in RBF_NETS)
    if name == "controller.rbf.centre_scale":
        return tuple(f"controller.rbf.centres_{n}" for n in RBF_NETS)
    return (name,)


def tuned_params(spec: TuneSpec, cfg: dict) -> tuple[AbstractParam, ...]:
    """Each name of ``tune.params`` as a tuned parameter on the tree of ``cfg``: positive
    values through their logarithm (a gamma as one scalar per network), centres free or
    ordered (``tune.centres``)."""
    out: list[AbstractParam] = []
    for k in spec.params:
        accs = tuple(accessor(key) for key in _keys_of(k))
        how = _TUNABLE[k][0]
        if how == "shared_log":
            out.append(SharedLogParam(k, accs))
        elif how == "log_scale":
            out.append(LogScaleParam(k, accs))
        elif how == "log_mean":
            out.append(LogParam(k, accs[0], mean=True))
        elif how == "centres":
            ordered = spec.centres == "ordered"
            if ordered and np.any(np.diff(np.asarray(cfg[k], float), axis=1) <= 0):
                raise ConfigError(f"tune.centres: 'ordered' needs increasing {k}")
            out.append(CentresParam(k, accs[0], ordered=ordered))
        elif how == "log":
            out.append(LogParam(k, accs[0]))
        elif how == "weights":
            net = k.rsplit(".", 1)[1] if k != "controller.mlp" else None
            hidden, nodes = cfg["controller.mlp.hidden"], cfg["controller.mlp.nodes"]
            lo, hi = net_slices(RBF_INPUTS, hidden, nodes)[net] if net else (0, None)
            out.append(WeightsParam(k, accs[0], lo, hi))
        else:
            raise AssertionError(f"{k}: unknown parametrisation {how!r}")
    return tuple(out)


def scenario_set(cfg: dict, sspec: SweepSpec, table: str, dtype) -> ScenarioParams:
    """A scenario set (``[tune.train]``...) as one batched tree, each leaf (B, ...) a NumPy array
    in ``dtype`` (the host arrays the tuner cuts into pieces). Built by one jitted program: made
    op by op under ``vmap``, each of its few dozen operations was a program of its own for XLA
    to compile (30-50 ms each on a first run)."""
    base, axes = sweep_base(cfg, sspec), sweep_axes(cfg, sspec, table)
    build = jax.jit(jax.vmap(lambda row: apply_axes(base, axes, row)))
    batch = build(np.asarray(sspec.values()))
    return jax.tree_util.tree_map(lambda x: np.asarray(x, dtype), batch)


class TuneSetup(NamedTuple):
    """A tuning problem as the configuration made it: the typed :class:`TuneProblem` the tuner
    runs, and the configs it came from (for the tuned gains, hashes and the evaluation)."""

    problem: TuneProblem
    raw_eval: dict  # the raw config evaluated before and after (its own sign and t_final)
    cfg_eval: dict
    cfg_train: dict  # resolved with the training sign, horizon and loss start


def _training(raw: dict, spec: TuneSpec, nodes: int | None = None):
    """What the tuner trains on for ``raw``: ``(raw_eval, cfg_eval, cfg_train, settings,
    batches, loss, loss_from)`` (the evaluation config raw and resolved, the training config
    resolved with the training sign, horizon and loss start, its settings, the train and
    validation sets as batched trees, the :class:`LossSpec`)."""
    raw_eval = copy.deepcopy(raw)
    raw_eval.pop("sweep", None)
    raw_eval.pop("tune", None)
    if nodes is not None:
        raw_eval = with_nodes(raw_eval, nodes, max(spec.nodes or [nodes]))
    cfg_eval = resolve(raw_eval)
    train_raw = copy.deepcopy(raw_eval)
    c = train_raw.setdefault("controller", {})
    c["sign"], c["sign_width"] = spec.train_sign, spec.train_sign_width
    sim = train_raw.setdefault("sim", {})
    sim["t_final"] = spec.t_final
    if not config_loop(cfg_eval).loss_reads_samples:  # else it reads them every sim.save_dt
        sim["save_dt"] = spec.t_final
    loss_from = spec.loss_start(cfg_eval["sim.settle_time"])
    sim["settle_time"] = loss_from
    cfg_train = resolve(train_raw)
    settings = sim_settings(cfg_train)
    batches = {
        name: scenario_set(cfg_train, getattr(spec, name), f"tune.{name}", settings.dtype)
        for name in ("train", "validate")
    }
    loss = LossSpec(
        weighting=spec.loss_weighting,
        weight_torque=spec.weight_torque,
        weight_variation=spec.weight_variation,
        divergence_penalty=spec.divergence_penalty,
        aggregate=spec.aggregate,
        cvar_alpha=spec.cvar_alpha,
        regret_weight=spec.regret_weight,
    )
    return raw_eval, cfg_eval, cfg_train, settings, batches, loss, loss_from


def _baseline_doc(spec: TuneSpec, cfg: dict | None = None) -> dict:
    """The tuned.json ``tune.baseline`` names, loaded and checked."""
    from .gains import load_gains

    try:
        return load_gains(spec.baseline)
    except AraError as e:  # a bad document, or a path that is no file
        lines = e.problems if isinstance(e, ConfigError) else [str(e)]
        raise ConfigError(
            [f"tune.baseline: {m.removeprefix('--gains: ')}" for m in lines]
        ) from None


def baseline_raw(raw: dict, spec: TuneSpec) -> dict:
    """The raw config of the gains the tuned ones are compared with: ``raw`` without its
    ``[sweep]`` and ``[tune]``, with ``tune.baseline``'s gains applied where it names a file."""
    from .gains import apply_gains

    out = copy.deepcopy(raw)
    out.pop("sweep", None)
    out.pop("tune", None)
    return out if spec.baseline is None else apply_gains(out, _baseline_doc(spec))


def baseline_losses(raw: dict, spec: TuneSpec) -> dict[str, np.ndarray]:
    """The baseline's loss of each part of each scenario, ``{"train": (B, J), "validate":
    (B', J)}`` (:meth:`~ara_jax.tune.tune.TuneProblem.parts_fn`), on the training sets as the
    tuner runs them (its sign, horizon, loss start and precision): what the ``"regret"``
    objective divides by, computed once."""
    _, _, cfg_train, settings, batches, loss, _ = _training(baseline_raw(raw, spec), spec)
    problem = TuneProblem((), params_from_config(cfg_train), batches, settings, loss)
    parts = jax.jit(problem.parts_fn())
    return {name: np.asarray(parts({}, b)) for name, b in batches.items()}


def make_problem(
    raw: dict, spec: TuneSpec, nodes: int | None = None, baseline: dict | None = None
) -> TuneSetup:
    """The problem ``[tune]`` describes (with ``nodes`` active RBF nodes out of the structure
    search's maximum, centres spread evenly over the configured range). With ``aggregate =
    "regret"`` its batches are :class:`~ara_jax.tune.tune.Scored` by ``baseline`` (what
    :func:`baseline_losses` returns; computed here when not given)."""
    raw_eval, cfg_eval, cfg_train, settings, batches, loss, loss_from = _training(raw, spec, nodes)
    fingerprint = config_hash(cfg_train, spec.train) + config_hash(cfg_eval, spec.validate)
    if spec.aggregate == "regret":
        baseline = baseline_losses(raw, spec) if baseline is None else baseline
        batches = {
            k: Scored(b, jnp.asarray(baseline[k], settings.dtype)) for k, b in batches.items()
        }
        digest = hashlib.sha256(np.asarray(baseline["train"], np.float64).tobytes())
        fingerprint += digest.hexdigest()[:16]
    problem = TuneProblem(
        tuned_params(spec, cfg_train),
        params_from_config(cfg_train),
        batches,
        settings,
        loss,
        gradient=GRADIENT_MODES[spec.gradient](),
        fingerprint=fingerprint,
        loss_from=loss_from,
        pieces=spec.pieces,
    )
    return TuneSetup(problem, raw_eval, cfg_eval, cfg_train)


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


def method_of(spec: TuneSpec) -> tuple[AbstractMethod, RunSpec]:
    """The method ``tune.method`` names, with its settings, and how long it runs."""
    run = RunSpec(steps=spec.steps, patience=spec.patience, checkpoint_every=spec.checkpoint_every)
    if spec.method == "gradient":
        return GradientMethod(optimizer=_optimizer(spec)), run
    try:
        import evosax  # noqa: F401
    except ImportError:
        raise ConfigError(
            "tune.method: 'cmaes' needs evosax; install it with: pip install 'ara-jax[es]'"
        ) from None
    return CMAESMethod(population=spec.population, sigma=spec.sigma, seed=spec.seed), run


def config_values(setup: TuneSetup, theta) -> dict[str, np.ndarray]:
    """The resolved keys' values (float64) that the parameters ``theta`` set."""
    problem = setup.problem
    tree = problem.decode(
        {k: jnp.asarray(v) for k, v in theta.items()}, params_from_config(setup.cfg_train)
    )
    return {
        key: np.asarray(accessor(key).get(tree), float)
        for p in problem.params
        for key in _keys_of(p.name)
    }


def with_nodes(raw: dict, n: int, n_max: int) -> dict:
    """The raw config with ``n`` active nodes out of ``n_max``: centres spread evenly over the
    configured range (padding nodes repeat the last centre and are masked off)."""
    raw = copy.deepcopy(raw)
    cfg = resolve(raw)
    rbf = raw.setdefault("controller", {}).setdefault("rbf", {})
    for net in RBF_NETS:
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


def tuned_raw(setup: TuneSetup, theta) -> dict:
    """The evaluation config with the tuned values written in as explicit keys."""
    raw = copy.deepcopy(setup.raw_eval)
    vals = config_values(setup, theta)
    ctrl = raw.setdefault("controller", {})
    rbf = ctrl.setdefault("rbf", {}) if "controller.rbf.centres_M" in setup.cfg_eval else None
    cfg = setup.cfg_eval
    mlp = ctrl.setdefault("mlp", {}) if cfg.get("controller.has_mlp") else None
    if rbf is not None:
        for net in RBF_NETS:  # write every network explicitly, so the JSON export is complete
            if mlp is None:  # a learned basis has no centres or widths
                rbf[f"centres_{net}"] = np.asarray(cfg[f"controller.rbf.centres_{net}"]).tolist()
                rbf[f"width_{net}"] = np.asarray(cfg[f"controller.rbf.width_{net}"]).tolist()
            rbf[f"gamma_{net}"] = np.asarray(cfg[f"controller.rbf.gamma_{net}"]).tolist()
        rbf.pop("centres", None)
        rbf.pop("width", None)
    if mlp is not None:  # the structure explicit, the weights as tuned (or as given)
        for name in ("hidden", "nodes", "activation", "output"):
            v = cfg[f"controller.mlp.{name}"]
            mlp[name] = list(v) if isinstance(v, tuple) else v
        mlp["weights"] = np.asarray(cfg["controller.mlp.weights"]).tolist()
    for k, v in vals.items():
        name = k.split(".")[-1]
        if k.startswith("controller.rbf."):
            rbf[name] = v.tolist()
        elif k.startswith("controller.mlp."):
            mlp[name] = v.tolist()
        elif k.startswith("flight."):
            raw.setdefault("flight", {})[name] = v.tolist()
        else:
            ctrl[name] = v.tolist()
    return raw
