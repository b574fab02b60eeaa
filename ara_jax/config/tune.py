"""``[tune]``: what to tune, how, and on which scenario sets.

::

    [tune]
    method = "gradient"            # or "cmaes" (evosax, the population as one batch)
    params = ["controller.rbf.width", "controller.rbf.centre_scale",
              "controller.rbf.gamma_M", "controller.rbf.gamma_C", "controller.rbf.gamma_G"]
    optimizer = "adam"             # any optax optimizer taking learning_rate
    learning_rate = 0.05
    schedule = "constant"          # constant | cosine | exponential
    steps = 30
    clip_norm = 0.0                # 0: no clipping
    train_sign = "tanh"            # the smooth sign while training
    train_sign_width = 0.05
    t_final = 3.0                  # training horizon (evaluation uses sim.t_final)
    loss_from = 2.0                # s: the tracking term integrates |e|^2 from here (default
                                   # sim.settle_time, capped at half the training horizon)
    loss_weighting = "uniform"     # or "time": int t |e|^2 dt from 0 (ITSE)
    weight_torque = 1e-8           # loss = tracking + w_tau int |tau|^2 + w_tv TV(tau)
    weight_variation = 1e-9
    divergence_penalty = 1.0       # a diverged scenario: penalty (1 + (T - t_div) / T) plus its
                                   # tracking term up to its last good state
    aggregate = "mean"             # over the scenarios: mean, max, cvar or regret
    cvar_alpha = 0.25              # cvar: the mean of the worst alpha fraction
    regret_weight = 10.0           # regret: each joint's loss over the baseline's, r, as
                                   # mean r + regret_weight mean max(0, r - 1)
    baseline = "old/tuned.json"    # the gains compared with (default: the config's own)
    checkpoint_every = 10
    patience = 0                   # early stopping on the validation loss (0: off)
    seed = 0
    centres = "free"               # or "ordered" (increasing along the nodes, per input)
    population = 16                # CMA-ES
    sigma = 0.3                    # CMA-ES initial step in the unconstrained parameters
    gradient = "auto"              # forward mode for few parameters, else reverse (adjoint)
    pieces = 8                     # each batch cut into this many pieces, run on the host's
                                   # threads at once (--threads); results depend on it, not on
                                   # the threads

    [tune.train]                   # two scenario sets in the sweep's syntax, disjoint
    mode = "random"
    samples = 16
    seed = 1
    [tune.train.axes]
    "plant.payload_mass" = { start = 0.0, stop = 2.0 }

    [tune.validate]
    ...

    [tune.holdout]                 # optional: a large held-out set, evaluated before and after
    ...                            # (median, 95th percentile, worst, divergences)

    [tune.envelope]                # where the gains are claimed for (default: the training
    num = 5                        # ranges): after tuning, tuned against baseline on this grid,
    [tune.envelope.axes]           # ends included, into tuned.json's envelope block
    "plant.payload_mass" = { start = 0.0, stop = 2.6, num = 7 }

    [tune.structure]
    nodes = [3, 5, 7, 9, 11]       # tune each node count (a mask over the maximum)
    batched = true                 # all counts as one batch (false: one after another)
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._declare import specs, subtables
from .._errors import AraError, ConfigError, Problems
from ..control.adaptive_rbf import RBF_ALIASES, RBF_INPUTS
from ..control.mlp import MLPParams, net_slices
from ..control.sign import SIGN_KINDS
from ..sim.params import (
    CONTROLLER_KINDS,
    FLIGHT_KINDS,
    RBF_NETS,
    RBFParams,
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
    AGGREGATES,
    GRADIENT_MODES,
    LOSS_WEIGHTINGS,
    PIECES,
    AbstractMethod,
    CMAESMethod,
    GradientMethod,
    LossSpec,
    RunSpec,
    Scored,
    TuneProblem,
)
from .build import accessor, params_from_config
from .free import flies
from .schema import belongs, resolve, sim_settings, suggest
from .sweep import (
    Axis,
    SweepSpec,
    check_p_axes,
    config_hash,
    parse_sweep,
    sweep_axes,
    sweep_base,
)

__all__ = [
    "TuneSpec",
    "TuneSetup",
    "parse_tune",
    "check_tune",
    "tune_hash",
    "make_problem",
    "tuned_params",
    "method_of",
    "config_values",
    "tuned_raw",
    "with_nodes",
    "parse_envelope",
    "baseline_raw",
    "baseline_losses",
    "ENVELOPE_NUM",
    "PARAM_KEYS",
    "PROBE_PARAMS",
]

# The tuning issue's 5-parameter probe problem: one width, one centre scale, the three gammas.
PROBE_PARAMS = (
    "controller.rbf.width",
    "controller.rbf.centre_scale",
    "controller.rbf.gamma_M",
    "controller.rbf.gamma_C",
    "controller.rbf.gamma_G",
)


def _tunable() -> dict[str, tuple[str, str, tuple[str, ...]]]:
    """``key -> (parametrisation, doc, the kinds that have it)`` for every key a kind (or its
    networks) declares tunable: ``tune.params`` takes these."""
    out: dict[str, tuple[str, str, list[str]]] = {}

    def add(key, f, kind):
        if f.tunable is None:
            return
        doc = f.tune_doc.format(name=key.rsplit(".", 1)[1])
        out.setdefault(key, (f.tunable, doc, []))[2].append(kind)

    for kind, cls in CONTROLLER_KINDS.items():
        for name, f in specs(cls).items():
            add(f"controller.{name}", f, kind)
        if "rbf" in subtables(cls):
            for name, f in {**RBF_ALIASES, **specs(RBFParams)}.items():
                add(f"controller.rbf.{name}", f, kind)
        if "mlp" in subtables(cls):  # a learned basis: all its weights, or one network's
            for f in specs(MLPParams).values():
                if f.tunable == "weights":
                    add("controller.mlp", f, kind)
                    for net in RBF_NETS:
                        add(f"controller.mlp.{net}", f, kind)
    for kind, cls in FLIGHT_KINDS.items():  # a free base's flight gains
        for name, f in specs(cls).items():
            add(f"flight.{name}", f, kind)
    return {k: (t, d, tuple(kinds)) for k, (t, d, kinds) in out.items()}


_TUNABLE = _tunable()
#: Tunable keys and what tuning them means. Positive quantities are tuned through their logarithm.
PARAM_KEYS = {k: doc for k, (_, doc, _) in _TUNABLE.items()}
TUNE_KEYS = {
    "method",
    "params",
    "optimizer",
    "learning_rate",
    "schedule",
    "steps",
    "clip_norm",
    "train_sign",
    "train_sign_width",
    "t_final",
    "loss_from",
    "loss_weighting",
    "aggregate",
    "cvar_alpha",
    "holdout",
    "weight_torque",
    "weight_variation",
    "divergence_penalty",
    "checkpoint_every",
    "patience",
    "seed",
    "centres",
    "population",
    "sigma",
    "train",
    "validate",
    "structure",
    "gradient",
    "pieces",
    "envelope",
    "baseline",
    "regret_weight",
}
#: Grid points per axis of ``[tune.envelope]`` where an axis gives none (its ends included, so
#: the grid holds the envelope's edges and corners).
ENVELOPE_NUM = 5
#: The most scenarios the default envelope's grid has: with more training axes than three its
#: axes get fewer points (at least 2 each: the corners).
ENVELOPE_MAX = 125


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    params: tuple[str, ...]
    train: SweepSpec
    validate: SweepSpec
    method: str = "gradient"
    optimizer: str = "adam"
    learning_rate: float = 0.05
    schedule: str = "constant"
    steps: int = 30
    clip_norm: float = 0.0
    train_sign: str = "tanh"
    train_sign_width: float = 0.05
    t_final: float = 3.0
    loss_from: float | None = None
    loss_weighting: str = "uniform"
    aggregate: str = "mean"
    cvar_alpha: float = 0.25
    holdout: SweepSpec | None = None
    weight_torque: float = 1e-8
    weight_variation: float = 1e-9
    divergence_penalty: float = 1.0
    checkpoint_every: int = 10
    patience: int = 0
    seed: int = 0
    centres: str = "free"
    population: int = 16
    sigma: float = 0.3
    gradient: str = "auto"
    nodes: tuple[int, ...] | None = None
    structure_batched: bool = True
    pieces: int = PIECES
    envelope: SweepSpec | None = None  # the grid the gains are claimed for (default: train's)
    baseline: str | None = None  # a tuned.json the gains are compared with (default: the config's)
    regret_weight: float = 10.0

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        return d

    def loss_start(self, settle_time: float) -> float:
        """The time (s) the tracking term integrates from: ``loss_from`` or the config's settle
        time capped at half the training horizon; 0 for ITSE."""
        if self.loss_weighting == "time":
            return 0.0
        if self.loss_from is not None:
            return float(self.loss_from)
        return min(float(settle_time), 0.5 * self.t_final)


def _num(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)


def parse_tune(raw: dict, cfg: dict | None = None) -> TuneSpec:
    """Parse and check ``[tune]``; every problem names its key."""
    t = raw.get("tune")
    if not isinstance(t, dict):
        raise ConfigError("tune: expected a [tune] table")
    p: list[str] = []
    for k in t:
        if k not in TUNE_KEYS:
            p.append(f"tune.{k}: unknown key{suggest(k, TUNE_KEYS, 'tune.')}")
    vals = {}

    def get(key, check, expected):
        if key not in t:
            return
        v = t[key]
        if not check(v):
            p.append(f"tune.{key}: expected {expected}, got {v!r}")
        else:
            vals[key] = v

    get("method", lambda v: v in ("gradient", "cmaes"), "'gradient' or 'cmaes'")
    get("optimizer", lambda v: isinstance(v, str), "an optax optimizer name")
    if "optimizer" in vals:
        import optax

        if not callable(getattr(optax, vals["optimizer"], None)):
            p.append(f"tune.optimizer: {vals['optimizer']!r} is not an optax optimizer")
    get("learning_rate", lambda v: _num(v) and v > 0, "a number > 0")
    get(
        "schedule",
        lambda v: v in ("constant", "cosine", "exponential"),
        "'constant', 'cosine' or 'exponential'",
    )
    for k in ("steps", "checkpoint_every", "population", "pieces"):
        get(
            k,
            lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1,
            "an integer >= 1",
        )
    for k in ("patience", "seed"):
        get(
            k,
            lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
            "an integer >= 0",
        )
    for k in ("clip_norm", "weight_torque", "weight_variation"):
        get(k, lambda v: _num(v) and v >= 0, "a number >= 0")
    for k in ("train_sign_width", "t_final", "divergence_penalty", "sigma"):
        get(k, lambda v: _num(v) and v > 0, "a number > 0")
    get("train_sign", lambda v: v in SIGN_KINDS, "'tanh', 'sat' or 'exact'")
    get("centres", lambda v: v in ("free", "ordered"), "'free' or 'ordered'")
    get("aggregate", lambda v: v in AGGREGATES, "'mean', 'max', 'cvar' or 'regret'")
    get("regret_weight", lambda v: _num(v) and v >= 0, "a number >= 0")
    get("baseline", lambda v: isinstance(v, str) and v, "the path of a tuned.json")
    get("loss_weighting", lambda v: v in LOSS_WEIGHTINGS, "'uniform' or 'time'")
    get("cvar_alpha", lambda v: _num(v) and 0 < v <= 1, "a number in (0, 1]")
    get("loss_from", lambda v: _num(v) and v >= 0, "a number >= 0 (s)")
    horizon = vals.get("t_final", TuneSpec.t_final)  # a bad t_final is reported above
    if "loss_from" in vals and vals["loss_from"] >= horizon:
        p.append(
            f"tune.loss_from: expected a time before the training horizon tune.t_final "
            f"({horizon:g} s), got {vals['loss_from']!r}"
        )
    if "loss_from" in vals and vals.get("loss_weighting") == "time":
        p.append("tune.loss_from: loss_weighting = 'time' integrates from 0; drop one")
    if "cvar_alpha" in vals and vals.get("aggregate", "mean") != "cvar":
        p.append("tune.cvar_alpha: only aggregate = 'cvar' reads it")
    if "regret_weight" in vals and vals.get("aggregate", "mean") != "regret":
        p.append("tune.regret_weight: only aggregate = 'regret' reads it")
    get("gradient", lambda v: v in GRADIENT_MODES, "'auto', 'forward' or 'reverse'")
    params = t.get("params")
    if not (isinstance(params, list) and params and all(isinstance(x, str) for x in params)):
        p.append(f"tune.params: expected a non-empty list of keys, got {params!r}")
        params = []
    for k in params:
        if k not in PARAM_KEYS:
            p.append(f"tune.params: {k!r} is not tunable{suggest(k, PARAM_KEYS)}")
    if len(set(params)) != len(params):
        p.append("tune.params: a key is listed twice")
    if "controller.rbf.centre_scale" in params and any(
        k.startswith("controller.rbf.centres_") for k in params
    ):
        p.append("tune.params: centre_scale and per-node centres cannot be tuned together")
    if "controller.rbf.width" in params and any(
        k.startswith("controller.rbf.width_") for k in params
    ):
        p.append("tune.params: a shared width and per-network widths cannot be tuned together")
    if cfg is not None:
        for k in params:
            table = k.split(".", 1)[0]
            if table == "flight" and "flight.kind" not in cfg:
                p.append(f"tune.params: {k} needs base.motion = 'free' (a flight controller)")
                continue
            own = cfg.get(f"{table}.kind")
            kinds = _TUNABLE[k][2] if k in _TUNABLE else (own,)
            if own not in kinds:
                who = " or ".join(repr(x) for x in kinds)
                p.append(f"tune.params: {k} needs {table}.kind = {who}")
        if cfg.get("flight.kind") and t.get("gradient") == "reverse":
            p.append(
                "tune.gradient: a free base's loop is differentiated in forward mode ('auto' "
                "or 'forward'; it has no adjoint here), got 'reverse'"
            )
        horizon = vals.get("t_final", TuneSpec.t_final)  # a dataclass field's default
        if cfg.get("flight.kind") and isinstance(horizon, (int, float)):
            h, T = float(cfg["sim.save_dt"]), float(horizon)
            if abs(T / h - round(T / h)) > 1e-6 * max(1.0, T / h):
                p.append(
                    f"tune.t_final: a free base's loss reads the saved samples (sim.save_dt = "
                    f"{h:g} s); expected a multiple of it, got {T:g}"
                )
    if cfg is not None:
        mlp = cfg.get("controller.has_mlp", False)
        for k in params:
            if belongs(k, "controller.mlp") and not mlp:
                p.append(f"tune.params: {k} needs controller.rbf.basis = 'mlp'")
            if mlp and k.startswith(("controller.rbf.centre", "controller.rbf.width")):
                p.append(f"tune.params: {k}: the mlp basis (controller.rbf.basis) has none")
    if cfg is not None:
        for k in params:
            if k not in PARAM_KEYS:  # said above
                continue
            if k in ("controller.rbf.leakage", "controller.anti_windup_gain") and (
                cfg.get(k) is None or cfg[k] <= 0
            ):
                p.append(f"tune.params: {k} is tuned from its config value; give one > 0")
            elif (
                k.startswith(("controller.", "flight."))
                and not k.startswith("controller.rbf.")
                and k in cfg
            ):
                if np.any(np.asarray(cfg[k]) <= 0):
                    p.append(
                        f"tune.params: {k} starts at {np.asarray(cfg[k]).tolist()}; its log "
                        "parametrisation needs values > 0"
                    )
    sets = {}
    for name in ("train", "validate"):
        sub = t.get(name)
        if not isinstance(sub, dict):
            p.append(f"tune.{name}: expected a [tune.{name}] table (a scenario set)")
            continue
        try:
            sets[name] = parse_sweep({"sweep": sub}, cfg, table=f"tune.{name}")
        except ConfigError as e:
            p += e.problems
    holdout = None
    if "holdout" in t:
        if not isinstance(t["holdout"], dict):
            p.append("tune.holdout: expected a [tune.holdout] table (a scenario set)")
        else:
            try:
                holdout = parse_sweep({"sweep": t["holdout"]}, cfg, table="tune.holdout")
            except ConfigError as e:
                p += e.problems
    if len(sets) == 2:
        a, b = sets["train"], sets["validate"]
        if {x.key for x in a.axes} == {x.key for x in b.axes}:
            va = {tuple(r) for r in np.round(a.values(), 12)}
            vb = {tuple(r) for r in np.round(b.values(), 12)}
            if va & vb:
                p.append(
                    "tune.validate: shares scenarios with tune.train; the sets must be disjoint"
                )
    envelope = None
    if "train" in sets:
        try:
            envelope = parse_envelope(t.get("envelope"), sets["train"], cfg)
        except ConfigError as e:
            p += e.problems
    nodes = None
    batched = True
    st = t.get("structure")
    if st is not None:
        if not isinstance(st, dict) or set(st) - {"nodes", "batched"}:
            p.append("tune.structure: expected a table with nodes = [..] (and batched = true)")
        else:
            batched = st.get("batched", True)
            if not isinstance(batched, bool):
                p.append(f"tune.structure.batched: expected true or false, got {batched!r}")
            nodes = st.get("nodes")
            if not (
                isinstance(nodes, list)
                and nodes
                and all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in nodes)
            ):
                p.append(f"tune.structure.nodes: expected a list of integers >= 1, got {nodes!r}")
                nodes = None
            elif cfg is not None and cfg.get("controller.has_mlp"):
                p.append(
                    "tune.structure: the mlp basis's node count is controller.mlp.nodes; a "
                    "structure search is the Gaussian basis's"
                )
                nodes = None
            elif cfg is not None and "controller.rbf.centres_M" not in cfg:
                nets = [k for k, c in CONTROLLER_KINDS.items() if "rbf" in subtables(c)]
                who = " or ".join(repr(k) for k in nets)
                p.append(f"tune.structure: needs controller.kind = {who} (a kind with networks)")
    if p:
        raise ConfigError(p)
    return TuneSpec(
        params=tuple(params),
        train=sets["train"],
        validate=sets["validate"],
        nodes=tuple(nodes) if nodes else None,
        structure_batched=bool(batched),
        holdout=holdout,
        envelope=envelope,
        **vals,
    )


def parse_envelope(env, train: SweepSpec, cfg: dict | None = None) -> SweepSpec | None:
    """``[tune.envelope]``: the region the tuned gains are claimed for, as the grid they are
    evaluated on (``axes``: a range ``{ start, stop }`` an axis, ``num`` points from end to end,
    :data:`ENVELOPE_NUM` unless given; a ``num`` beside ``axes`` sets every axis's). Absent: the
    training set's ranges (a ``values`` axis from its least to its largest value; seeds, and an
    axis of one value, are not a region and are left out), at most :data:`ENVELOPE_MAX`
    scenarios. None when nothing is left (a training set of seeds alone)."""
    table = "tune.envelope"
    if env is None:
        ranged = [a for a in train.axes if not a.key.endswith(".seed")]
        ranged = [a for a in ranged if (max(a.values) > min(a.values) if a.values else True)]
        num = ENVELOPE_NUM
        while len(ranged) and num > 2 and num ** len(ranged) > ENVELOPE_MAX:
            num -= 1
        axes = [
            Axis(
                key=a.key,
                start=float(min(a.values) if a.values else a.start),
                stop=float(max(a.values) if a.values else a.stop),
                num=num,
            )
            for a in ranged
        ]
        return SweepSpec(axes=tuple(axes), mode="grid") if axes else None
    if not isinstance(env, dict) or set(env) - {"axes", "num"}:
        raise ConfigError(f"{table}: expected a table with axes = {{ key = {{ start, stop }} }}")
    num = env.get("num", ENVELOPE_NUM)
    if isinstance(num, bool) or not isinstance(num, int) or num < 2:
        raise ConfigError(f"{table}.num: expected an integer >= 2, got {num!r}")
    axes = env.get("axes")
    if not isinstance(axes, dict) or not axes:
        raise ConfigError(f"{table}.axes: expected a table of axes {{ start, stop }}")
    p, grid = [], {}
    for key, a in axes.items():
        if not isinstance(a, dict) or not {"start", "stop"} <= set(a) or set(a) - {
            "start", "stop", "num", "log"
        }:  # fmt: skip
            p.append(f"{table}.axes.{key}: expected {{ start, stop }} (and num), got {a!r}")
            continue
        if _num(a["start"]) and _num(a["stop"]) and not a["start"] < a["stop"]:
            p.append(f"{table}.axes.{key}: expected start < stop, got {a['start']}, {a['stop']}")
            continue
        grid[key] = {"num": num, **a}
    if p:
        raise ConfigError(p)
    return parse_sweep({"sweep": {"mode": "grid", "axes": grid}}, cfg, table=table)


def tune_hash(raw: dict) -> str:
    """sha256 of a raw config as a whole (its ``[tune]`` included): a finished run in a folder is
    this run when its tuned.json carries the same (``provenance.tune_sha256``)."""
    import hashlib
    import json

    from ..io.files import to_jsonable

    return hashlib.sha256(json.dumps(to_jsonable(raw), sort_keys=True).encode()).hexdigest()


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
    """A scenario set (``[tune.train]``...) as one batched tree, each leaf (B, ...) in ``dtype``."""
    base, axes = sweep_base(cfg, sspec), sweep_axes(cfg, sspec, table)
    batch = jax.vmap(lambda row: apply_axes(base, axes, row))(jnp.asarray(sspec.values()))
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), batch)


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
    if not flies(cfg_eval):  # a free base's loss reads its saved samples (sim.save_dt)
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
