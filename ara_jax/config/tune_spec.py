"""``[tune]`` parsed and checked: :class:`TuneSpec`, every key with its default in the
docstring of :mod:`ara_jax.config.tune` (the face of this module and :mod:`.tune_problem`)."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

from .._declare import specs, subtables
from .._errors import ConfigError
from ..control.adaptive_rbf import RBF_ALIASES
from ..control.mlp import MLPParams
from ..control.sign import SIGN_KINDS
from ..sim.params import (
    CONTROLLER_KINDS,
    FLIGHT_KINDS,
    RBF_NETS,
    RBFParams,
)
from ..tune.tune import (
    AGGREGATES,
    GRADIENT_MODES,
    LOSS_WEIGHTINGS,
    PIECES,
)
from .schema import belongs, suggest
from .sweep import (
    Axis,
    SweepSpec,
    parse_sweep,
)

__all__ = [
    "TuneSpec",
    "parse_tune",
    "parse_envelope",
    "envelope_of",
    "tune_hash",
    "ENVELOPE_NUM",
    "ENVELOPE_MAX",
    "TUNE_KEYS",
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
    vals = _scalars(t, p)
    params = _params(t, vals, cfg, p)
    sets, holdout, envelope = _sets(t, cfg, p)
    nodes, batched = _structure(t, cfg, p)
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


def _scalars(t: dict, p: list[str]) -> dict:
    """``[tune]``'s settings (every key but the params, the sets and the structure), each
    checked, with the checks between them; a problem is added to ``p``."""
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
    return vals


def _params(t: dict, vals: dict, cfg: dict | None, p: list[str]) -> list[str]:
    """``tune.params``: tunable keys, once each, that the config's kinds read and whose
    log parametrisation can start from the config's values."""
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
    return params


def _sets(t: dict, cfg: dict | None, p: list[str]):
    """``(sets, holdout, envelope)``: the train and validate sets (disjoint), the held-out
    set and the envelope over the training set, each None where absent or refused."""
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
    return sets, holdout, envelope


def _structure(t: dict, cfg: dict | None, p: list[str]):
    """``(nodes, batched)`` of ``[tune.structure]``: a node-count search of the Gaussian
    basis."""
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
    return nodes, batched


def envelope_of(sset: SweepSpec, num: int | None = None) -> SweepSpec | None:
    """The region a scenario set spans, as an envelope's grid: each axis from its least to its
    largest value (:meth:`~.sweep.Axis.span`; seeds, and an axis of one value, are not a region
    and are left out), ``num`` points an axis, or without ``num`` :data:`ENVELOPE_NUM`, fewer
    where more would make over :data:`ENVELOPE_MAX` scenarios. None when nothing is left."""
    ranged = [a for a in sset.axes if not a.key.endswith(".seed") and a.span()[1] > a.span()[0]]
    if num is None:
        num = ENVELOPE_NUM
        while len(ranged) and num > 2 and num ** len(ranged) > ENVELOPE_MAX:
            num -= 1
    axes = tuple(Axis(key=a.key, start=a.span()[0], stop=a.span()[1], num=num) for a in ranged)
    return SweepSpec(axes=axes, mode="grid") if axes else None


def parse_envelope(env, train: SweepSpec, cfg: dict | None = None) -> SweepSpec | None:
    """``[tune.envelope]``: the region the tuned gains are claimed for, as the grid they are
    evaluated on (``axes``: a range ``{ start, stop }`` an axis, ``num`` points from end to end,
    :data:`ENVELOPE_NUM` unless given; a ``num`` beside ``axes`` sets every axis's). Absent: the
    training set's ranges (a ``values`` axis from its least to its largest value; seeds, and an
    axis of one value, are not a region and are left out), at most :data:`ENVELOPE_MAX`
    scenarios. None when nothing is left (a training set of seeds alone)."""
    table = "tune.envelope"
    if env is None:
        return envelope_of(train)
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
    import json

    from ..io.files import to_jsonable

    return hashlib.sha256(json.dumps(to_jsonable(raw), sort_keys=True).encode()).hexdigest()
