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
    aggregate = "mean"             # over the scenarios: mean, max or cvar
    cvar_alpha = 0.25              # cvar: the mean of the worst alpha fraction
    checkpoint_every = 10
    patience = 0                   # early stopping on the validation loss (0: off)
    seed = 0
    centres = "free"               # or "ordered" (increasing along the nodes, per input)
    population = 16                # CMA-ES
    sigma = 0.3                    # CMA-ES initial step in the unconstrained parameters
    gradient = "auto"              # forward mode for few parameters, else reverse (adjoint)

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

    [tune.structure]
    nodes = [3, 5, 7, 9, 11]       # tune each node count (a mask over the maximum)
    batched = true                 # all counts as one batch (false: one after another)
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._errors import ConfigError
from ..batch.spec import SweepSpec, parse_sweep

__all__ = ["TuneSpec", "parse_tune", "PARAM_KEYS", "PROBE_PARAMS"]

# The tuning issue's 5-parameter probe problem: one width, one centre scale, the three gammas.
PROBE_PARAMS = (
    "controller.rbf.width",
    "controller.rbf.centre_scale",
    "controller.rbf.gamma_M",
    "controller.rbf.gamma_C",
    "controller.rbf.gamma_G",
)

#: Tunable keys: (kind, doc). Positive quantities are tuned through their logarithm.
PARAM_KEYS = {
    "controller.rbf.width": "one log-width shared by every node of every network",
    "controller.rbf.centre_scale": "one log-scale multiplying every centre",
    **{f"controller.rbf.width_{n}": f"log-width per node of the {n} network" for n in "MCG"},
    **{
        f"controller.rbf.centres_{n}": f"centres per input and node of the {n} network"
        for n in "MCG"
    },
    **{f"controller.rbf.gamma_{n}": f"log adaptation gain of the {n} network" for n in "MCG"},
    **{f"controller.{g}": f"log {g}, per joint" for g in ("Kp", "Ki", "K", "mu")},
    "controller.anti_windup_gain": "log back-calculation gain",
    "controller.rbf.leakage": "log leakage (sigma-modification)",
}
AGGREGATES = ("mean", "max", "cvar")
LOSS_WEIGHTINGS = ("uniform", "time")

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
}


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
            import difflib

            close = difflib.get_close_matches(k, sorted(TUNE_KEYS), n=1)
            p.append(
                f"tune.{k}: unknown key" + (f"; did you mean tune.{close[0]}?" if close else "")
            )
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
    for k in ("steps", "checkpoint_every", "population"):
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
    get("train_sign", lambda v: v in ("tanh", "sat", "exact", "sign"), "'tanh', 'sat' or 'exact'")
    get("centres", lambda v: v in ("free", "ordered"), "'free' or 'ordered'")
    get("aggregate", lambda v: v in AGGREGATES, "'mean', 'max' or 'cvar'")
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
    get("gradient", lambda v: v in ("auto", "forward", "reverse"), "'auto', 'forward' or 'reverse'")
    params = t.get("params")
    if not (isinstance(params, list) and params and all(isinstance(x, str) for x in params)):
        p.append(f"tune.params: expected a non-empty list of keys, got {params!r}")
        params = []
    for k in params:
        if k not in PARAM_KEYS:
            import difflib

            close = difflib.get_close_matches(k, list(PARAM_KEYS), n=1)
            p.append(
                f"tune.params: {k!r} is not tunable"
                + (f"; did you mean {close[0]}?" if close else "")
            )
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
    if cfg is not None and cfg["controller.kind"] != "adaptive_rbf":
        rbf = [k for k in params if k.startswith("controller.rbf.")]
        if rbf:
            p.append(f"tune.params: {rbf[0]} needs controller.kind = 'adaptive_rbf'")
    if cfg is not None:
        for k in params:
            if k in ("controller.rbf.leakage", "controller.anti_windup_gain") and (
                cfg.get(k) is None or cfg[k] <= 0
            ):
                p.append(f"tune.params: {k} is tuned from its config value; give one > 0")
            elif k.startswith("controller.") and not k.startswith("controller.rbf.") and k in cfg:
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
            elif cfg is not None and cfg["controller.kind"] != "adaptive_rbf":
                p.append("tune.structure: needs controller.kind = 'adaptive_rbf'")
    if p:
        raise ConfigError(p)
    return TuneSpec(
        params=tuple(params),
        train=sets["train"],
        validate=sets["validate"],
        nodes=tuple(nodes) if nodes else None,
        structure_batched=bool(batched),
        holdout=holdout,
        **vals,
    )
