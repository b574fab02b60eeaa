"""Tuned gains as JSON (``tuned.json``): export, strict loading, and applying them to a config.

Schema ``ara-jax/tuned-gains``, version 1::

    {
      "schema": "ara-jax/tuned-gains", "version": 1,
      "controller": {
        "kind": "adaptive_rbf",
        "Kp": [2], "Ki": [2], "K": [2], "mu": [2],   # the kind's gains (its declaration), > 0
        "sign": "exact", "sign_width": 0.05,          # the sign used for evaluation
        "anti_windup": ..., "anti_windup_gain": ...,  # optional, where the kind has them
        "rbf": {"nodes": 7,                           # a kind with networks (adaptive_rbf)
                "M": {"centres": [[nodes] x 2], "widths": [nodes], "gamma": [2]},
                "C": {"centres": [[nodes] x 4], "widths": [nodes], "gamma": [2]},
                "G": {"centres": [[nodes] x 2], "widths": [nodes], "gamma": [2]}}
        # another centred basis (control/basis.py: BASIS_KINDS) adds its name: "basis": "imq";
        # a learned basis (controller.rbf.basis = "mlp") instead: no centres, widths or nodes
        # "rbf": {"basis": "mlp", "M": {"gamma": [2]}, "C": {...}, "G": {...}},
        # "mlp": {"hidden": [16, 16], "nodes": 7, "activation": "tanh", "output": "sigmoid",
        #         "weights": [P]}      # inline, flat (docs/learned.md: the layout)
      },
      "flight": {"kind": "geometric", "kx": [3], "kv": [3], "kR": [3], "kW": [3],
                 "arm_compensation": "static"},   # a free base's tuned flight gains (optional)
      "provenance": {...},   # ara_jax version, config sha256, scenario sets, steps, wall time
      "metrics": {...},      # before and after, train and validation sets
      "envelope": {          # where the gains were compared with a baseline (optional)
        "axes": [{"key": "plant.payload_mass", "start": 0.0, "stop": 2.6, "num": 7,
                  "unit": "kg"}, ...],
        "baseline": "config",            # or the tuned.json named by tune.baseline
        "metric": "rms_error_settled",   # the error compared, a ratio tuned / baseline
        "scenarios": 42, "feasible": 38, "compared": 38,
        "joints": [{"median": r, "p95": r, "worst": r, "worse_fraction": f}, ...],
        "worse_fraction": f,             # any joint worse, over the scenarios compared
        "end_effector": {...},           # a free base: the same of ee_error_rms_settled
        "grid": {"values": [[...]], "feasible": [...], "margin": [...],
                 "tuned": [[...]], "baseline": [[...]]}   # each grid scenario
      }
    }

Which gains a kind writes is its declaration (the fields declared with ``gain=True``: robust and
adaptive_rbf Kp, Ki, K, mu; pd and computed_torque Kp, Kd). Files written before the kinds
declared their own fields hold all five of Kp, Ki, K, mu, Kd for every kind: a gain of another
kind is accepted on reading and not applied.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .._declare import specs, subtables
from .._errors import ConfigError
from ..control.antiwindup import ANTI_WINDUP_KINDS
from ..control.basis import BASIS_KINDS
from ..control.mlp import ACTIVATIONS, OUTPUTS, n_weights
from ..control.sign import SIGN_KINDS, SMOOTH_SIGNS
from ..sim.params import CONTROLLER_KINDS, FLIGHT_KINDS, RBF_INPUTS
from .build import params_from_config
from .schema import shown

__all__ = [
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "gains_from_config",
    "gains_from_params",
    "flight_gains",
    "load_gains",
    "validate_gains",
    "apply_gains",
    "write_gains",
    "kind_gains",
    "ALL_GAINS",
    "ENVELOPE_FIELDS",
    "ENVELOPE_STATS",
]

SCHEMA_NAME = "ara-jax/tuned-gains"
SCHEMA_VERSION = 1
TOP = {"schema", "version", "controller", "provenance", "metrics"}
#: Optional top-level blocks: a free base's flight controller (its kind, gains, compensation).
OPTIONAL_TOP = {"flight", "envelope"}
#: The ``envelope`` block's fields (:func:`_envelope`); ``end_effector`` only on a free base.
ENVELOPE_FIELDS = {"axes", "baseline", "metric", "scenarios", "feasible", "compared", "joints",
                   "worse_fraction", "grid"}  # fmt: skip
ENVELOPE_STATS = ("median", "p95", "worst", "worse_fraction")
NETS = RBF_INPUTS
SIGNS = tuple(SIGN_KINDS)


def kind_gains(kind: str) -> tuple[str, ...]:
    """The gains a controller kind writes to tuned.json: its fields declared ``gain=True``."""
    return tuple(k for k, f in specs(CONTROLLER_KINDS[kind]).items() if f.gain)


#: Every kind's gains: what a file of any kind (or of an earlier version) may hold.
ALL_GAINS = tuple(dict.fromkeys(g for k in CONTROLLER_KINDS for g in kind_gains(k)))


def _optional(kind: str) -> set[str]:
    """The optional controller fields of a kind: the anti-windup where it has one (written when
    it differs from the paper's controller), and every other kind's gains (read, not applied)."""
    own = specs(CONTROLLER_KINDS[kind])
    keys = ("anti_windup", "anti_windup_gain", "sign", "sign_width")
    return {k for k in keys if k in own} | set(ALL_GAINS)


def _centred(basis: str) -> bool:
    """Whether the basis ``basis`` (a registered name) reads centres, widths and nodes."""
    return BASIS_KINDS[basis].centred


def _has_rbf(kind) -> bool:
    return kind in CONTROLLER_KINDS and "rbf" in subtables(CONTROLLER_KINDS[kind])


def flight_gains(kind: str) -> tuple[str, ...]:
    """The gains a flight controller kind writes to tuned.json: its fields declared
    ``gain=True``."""
    return tuple(k for k, f in specs(FLIGHT_KINDS[kind]).items() if f.gain)


def _flight_block(flight) -> dict:
    """tuned.json's ``flight`` block of a flight controller's parameters (a flight kind's
    module of the tree, concrete): its kind, gains and arm compensation."""
    kind = type(flight).kind
    out: dict[str, Any] = {"kind": kind}
    for g in flight_gains(kind):
        out[g] = [float(v) for v in np.asarray(getattr(flight, g), float).reshape(-1)]
    if hasattr(flight, "arm_compensation"):
        out["arm_compensation"] = flight.arm_compensation
    return out


def gains_from_params(
    ctrl, provenance: dict | None = None, metrics: dict | None = None, flight=None
):  # fmt: skip
    """The tuned.json document of a controller's parameters (a kind's parameter module of the
    tree, its values concrete): the kind's gains, its sign, anti-windup and networks; with
    ``flight`` (a free base's flight parameters) its gains in a ``flight`` block."""
    kind = type(ctrl).kind
    own = specs(type(ctrl))
    vec = lambda x: [float(v) for v in np.asarray(x, float).reshape(-1)]  # noqa: E731
    c: dict[str, Any] = {"kind": kind}
    for g in kind_gains(kind):
        c[g] = vec(getattr(ctrl, g))
    if "sign" in own:  # the kinds with a switching term
        c["sign"] = "exact" if ctrl.sign == "sign" else ctrl.sign
        c["sign_width"] = float(ctrl.sign_width)
    if getattr(ctrl, "anti_windup", "none") != "none":
        c["anti_windup"] = ctrl.anti_windup
        c["anti_windup_gain"] = float(ctrl.anti_windup_gain)
    if _has_rbf(kind) and ctrl.rbf.basis == "mlp":
        r, m = ctrl.rbf, ctrl.mlp
        rbf = {"basis": "mlp"}
        for net in NETS:
            gam = np.broadcast_to(np.asarray(getattr(r, f"gamma_{net}"), float), (2,))
            rbf[net] = {"gamma": gam.tolist()}
        if r.leakage is not None:
            rbf["leakage"] = float(r.leakage)
        c["rbf"] = rbf
        c["mlp"] = {
            "hidden": list(m.hidden), "nodes": int(m.nodes), "activation": m.activation,
            "output": m.output, "weights": vec(m.weights),
        }  # fmt: skip
    elif _has_rbf(kind):
        r = ctrl.rbf
        nmax = min(np.shape(getattr(r, f"centres_{n}"))[1] for n in NETS)
        n = int(round(float(r.nodes))) if r.nodes is not None else nmax
        rbf: dict[str, Any] = {"nodes": n}
        if r.basis != BASIS_KINDS.default:  # another centred basis: its name (the paper's none)
            rbf["basis"] = r.basis
        for net in NETS:
            cen = np.asarray(getattr(r, f"centres_{net}"), float)
            # One width per configured node (a number broadcasts); the active ones are exported.
            wid = np.broadcast_to(np.asarray(getattr(r, f"width_{net}"), float), (cen.shape[1],))
            gam = np.broadcast_to(np.asarray(getattr(r, f"gamma_{net}"), float), (2,))
            rbf[net] = {
                "centres": cen[:, :n].tolist(), "widths": wid[:n].tolist(), "gamma": gam.tolist()
            }  # fmt: skip
        if r.leakage is not None:
            rbf["leakage"] = float(r.leakage)
        c["rbf"] = rbf
    doc = {"schema": SCHEMA_NAME, "version": SCHEMA_VERSION, "controller": c}
    if flight is not None and flight_gains(type(flight).kind):
        doc["flight"] = _flight_block(flight)
    return {**doc, "provenance": provenance or {}, "metrics": metrics or {}}


def gains_from_config(cfg: dict, provenance: dict | None = None, metrics: dict | None = None):
    """The gains of a resolved config as a tuned.json document (its tree's controller, and a
    free base's flight controller)."""
    tree = params_from_config(cfg)
    return gains_from_params(tree.controller, provenance, metrics, tree.flight)


def _fail(problems):
    raise ConfigError(problems)


def _vec(where: str, v, n: int, problems: list, positive=True, nonneg=False):
    ok = (
        isinstance(v, list)
        and len(v) == n
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
    )
    if not ok:
        problems.append(f"{where}: expected {n} numbers, got {shown(v)}")
        return
    if not all(math.isfinite(x) for x in v):
        problems.append(f"{where}: expected finite values, got {shown(v)}")
    elif positive and not all(x > 0 for x in v):
        problems.append(f"{where}: expected values > 0, got {shown(v)}")
    elif nonneg and not all(x >= 0 for x in v):
        problems.append(f"{where}: expected values >= 0, got {shown(v)}")


def _fields(where: str, d, required: set, problems: list, optional: set = frozenset()) -> bool:
    if not isinstance(d, dict):
        problems.append(f"{where}: expected an object")
        return False
    for k in sorted(required - set(d)):
        problems.append(f"{where}.{k}: missing field")
    for k in sorted(set(d) - required - optional):
        problems.append(f"{where}.{k}: unknown field")
    return True


def _number(where: str, v, problems: list, lo: float = 0.0, open_: bool = True) -> None:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if not ok or (v <= lo if open_ else v < lo):
        bound = f"> {lo:g}" if open_ else f">= {lo:g}"
        problems.append(f"{where}: expected a finite number {bound}, got {v!r}")


def validate_gains(doc: Any, source: str = "gains") -> dict:
    """Check a tuned.json document strictly; raise ConfigError naming each bad field."""
    p: list[str] = []
    if not _fields(source, doc, TOP, p, OPTIONAL_TOP):
        _fail(p)
    if "flight" in doc:
        _flight(source, doc["flight"], p)
    if "envelope" in doc:
        _envelope(f"{source}.envelope", doc["envelope"], p)
    if doc.get("schema") != SCHEMA_NAME:
        p.append(f"{source}.schema: expected {SCHEMA_NAME!r}, got {doc.get('schema')!r}")
    v = doc.get("version")
    if isinstance(v, bool) or not isinstance(v, int):
        p.append(f"{source}.version: expected an integer, got {v!r}")
    elif v > SCHEMA_VERSION:
        p.append(
            f"{source}.version: {v} is newer than this ara-jax reads ({SCHEMA_VERSION}); "
            "upgrade ara-jax"
        )
    elif v < 1:
        p.append(f"{source}.version: expected >= 1, got {v}")
    for k in ("provenance", "metrics"):
        if k in doc and not isinstance(doc[k], dict):
            p.append(f"{source}.{k}: expected an object")
    c = doc.get("controller")
    if isinstance(c, dict):
        kind = c.get("kind")
        known = kind in CONTROLLER_KINDS
        gains = kind_gains(kind) if known else ALL_GAINS
        signed = not known or "sign" in specs(CONTROLLER_KINDS[kind])
        req = {"kind", *gains} | ({"sign", "sign_width"} if signed else set())
        req |= {"rbf"} if _has_rbf(kind) else set()
        optional = _optional(kind) if known else {"anti_windup", "anti_windup_gain"}
        optional = optional | ({"mlp"} if _has_rbf(kind) else set())
        _fields(f"{source}.controller", c, req, p, optional - req)
        if "anti_windup" in c and c["anti_windup"] not in ANTI_WINDUP_KINDS:
            p.append(
                f"{source}.controller.anti_windup: expected one of {list(ANTI_WINDUP_KINDS)}, "
                f"got {c['anti_windup']!r}"
            )
        if "anti_windup_gain" in c:
            _number(f"{source}.controller.anti_windup_gain", c["anti_windup_gain"], p)
        if not known:
            p.append(
                f"{source}.controller.kind: expected one of {list(CONTROLLER_KINDS)}, got {kind!r}"
            )
        for g in ALL_GAINS:
            if g in c:
                _vec(f"{source}.controller.{g}", c[g], 2, p)
        if "sign" in c and c["sign"] not in SIGNS:
            p.append(f"{source}.controller.sign: expected one of {list(SIGNS)}, got {c['sign']!r}")
        sw = c.get("sign_width")
        if "sign_width" in c and not (
            isinstance(sw, (int, float))
            and not isinstance(sw, bool)
            and math.isfinite(sw)
            and sw > 0
        ):
            p.append(f"{source}.controller.sign_width: expected a finite number > 0, got {sw!r}")
        basis = c["rbf"].get("basis") if isinstance(c.get("rbf"), dict) else None
        if basis is not None and basis not in BASIS_KINDS:
            p.append(f"{source}.controller.rbf.basis: expected one of {list(BASIS_KINDS)}, got "
                     f"{basis!r}")  # fmt: skip
        learned = _has_rbf(kind) and basis in BASIS_KINDS and not _centred(basis)
        if learned:
            _learned(source, c, p)
        elif "mlp" in c:
            p.append(f"{source}.controller.mlp: only controller.rbf.basis = 'mlp' has one")
        if _has_rbf(kind) and "rbf" in c and not learned:
            rbf = c["rbf"]
            if _fields(f"{source}.controller.rbf", rbf, {"nodes", *NETS}, p, {"leakage", "basis"}):
                if "leakage" in rbf:
                    _number(f"{source}.controller.rbf.leakage", rbf["leakage"], p, open_=False)
                n = rbf.get("nodes")
                if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                    p.append(f"{source}.controller.rbf.nodes: expected an integer >= 1, got {n!r}")
                    n = None
                for net, inputs in NETS.items():
                    where = f"{source}.controller.rbf.{net}"
                    d = rbf.get(net)
                    if not _fields(where, d, {"centres", "widths", "gamma"}, p) or n is None:
                        continue
                    cen = d.get("centres")
                    if not (
                        isinstance(cen, list)
                        and len(cen) == inputs
                        and all(isinstance(r, list) for r in cen)
                    ):
                        p.append(f"{where}.centres: expected {inputs} lists of {n} numbers")
                    else:
                        for i, r in enumerate(cen):
                            _vec(f"{where}.centres[{i}]", r, n, p, positive=False)
                    if "widths" in d:
                        _vec(f"{where}.widths", d["widths"], n, p)
                    if "gamma" in d:
                        _vec(f"{where}.gamma", d["gamma"], 2, p)
    if p:
        _fail(p)
    return doc


def _flight(source: str, f: Any, p: list) -> None:
    """Check a ``flight`` block: a known flight kind with gains, each a 3-vector (positive
    where tuned through its logarithm, else non-negative), and a known arm compensation where
    the kind has one."""
    where = f"{source}.flight"
    if not isinstance(f, dict):
        p.append(f"{where}: expected an object")
        return
    kind = f.get("kind")
    with_gains = [k for k in FLIGHT_KINDS if flight_gains(k)]
    if kind not in with_gains:
        p.append(f"{where}.kind: expected one of {with_gains}, got {kind!r}")
        return
    own = specs(FLIGHT_KINDS[kind])
    opt = {"arm_compensation"} & set(own)
    if not _fields(where, f, {"kind", *flight_gains(kind)}, p, opt):
        return
    for g in flight_gains(kind):
        if g in f:  # a gain tuned through its logarithm is positive, any other at least 0
            log = own[g].tunable is not None
            _vec(f"{where}.{g}", f[g], own[g].n, p, positive=log, nonneg=not log)
    if "arm_compensation" in f and f["arm_compensation"] not in own["arm_compensation"].choices:
        p.append(
            f"{where}.arm_compensation: expected one of "
            f"{list(own['arm_compensation'].choices)}, got {f['arm_compensation']!r}"
        )


def _stat_block(where: str, d: Any, p: list) -> None:
    """A ratio's statistics: each of :data:`ENVELOPE_STATS` a number >= 0 or null (nothing
    compared); the fraction within [0, 1]."""
    if not _complete(where, d, set(ENVELOPE_STATS), p):
        return
    for k in ENVELOPE_STATS:
        v, top = d[k], 1.0 if k == "worse_fraction" else math.inf
        if not (v is None or (_finite(v) and 0 <= v <= top)):
            within = "in [0, 1]" if top == 1.0 else ">= 0"
            p.append(f"{where}.{k}: expected a number {within} or null, got {v!r}")


def _complete(where: str, d, required: set, p: list, optional: set = frozenset()) -> bool:
    """:func:`_fields`, and whether every required field is there to be read."""
    return _fields(where, d, required, p, optional) and required <= set(d)


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _envelope(where: str, env: Any, p: list) -> None:
    """The ``envelope`` block: axes with ``start < stop`` and a grid of ``num >= 2`` points,
    counts, a statistics block per joint (and the end effector's on a free base), the grid's
    rows of as many scenarios as counted."""
    if not _complete(where, env, ENVELOPE_FIELDS, p, {"end_effector"}):
        return
    axes = env["axes"]
    if not (isinstance(axes, list) and axes):
        p.append(f"{where}.axes: expected a non-empty list of axes")
        axes = []
    for i, a in enumerate(axes):
        w = f"{where}.axes[{i}]"
        if not _complete(w, a, {"key", "start", "stop", "num"}, p, {"unit"}):
            continue
        if not isinstance(a["key"], str):
            p.append(f"{w}.key: expected a config key, got {a['key']!r}")
        nums = [a[k] for k in ("start", "stop")]
        if not all(_finite(x) for x in nums):
            p.append(f"{w}: expected numbers start and stop, got {nums}")
        elif not nums[0] < nums[1]:
            p.append(f"{w}: expected start < stop, got {nums}")
        n = a["num"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 2:
            p.append(f"{w}.num: expected an integer >= 2, got {n!r}")
    if not isinstance(env["baseline"], str) or not env["baseline"]:
        p.append(f"{where}.baseline: expected 'config' or the path of a tuned.json")
    if not isinstance(env["metric"], str):
        p.append(f"{where}.metric: expected a metric's name, got {env['metric']!r}")
    counts = [env[k] for k in ("scenarios", "feasible", "compared")]
    if not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in counts):
        p.append(f"{where}: expected counts scenarios, feasible, compared >= 0, got {counts}")
    elif not counts[0] >= counts[1] >= counts[2]:
        p.append(f"{where}: expected scenarios >= feasible >= compared, got {counts}")
    joints = env["joints"]
    if not (isinstance(joints, list) and joints):
        p.append(f"{where}.joints: expected a statistics block per joint")
    else:
        for j, d in enumerate(joints):
            _stat_block(f"{where}.joints[{j}]", d, p)
    if "end_effector" in env:
        _stat_block(f"{where}.end_effector", env["end_effector"], p)
    wf = env["worse_fraction"]
    if wf is not None and not (isinstance(wf, (int, float)) and 0 <= wf <= 1):
        p.append(f"{where}.worse_fraction: expected a number in [0, 1] or null, got {wf!r}")
    g = env["grid"]
    if _complete(f"{where}.grid", g, {"values", "feasible", "margin", "tuned", "baseline"}, p):
        n = counts[0] if isinstance(counts[0], int) else None
        for k in ("values", "feasible", "margin", "tuned", "baseline"):
            if not isinstance(g[k], list) or (n is not None and len(g[k]) != n):
                p.append(f"{where}.grid.{k}: expected a list of {n} rows (one a scenario)")


def _learned(source: str, c: dict, p: list) -> None:
    """Check a learned basis's networks (their gammas) and its ``mlp`` block (the structure and
    the weights, whose length the structure fixes)."""
    rbf = c["rbf"]
    where = f"{source}.controller.rbf"
    if rbf.get("basis") != "mlp":
        p.append(f"{where}.basis: expected 'mlp' (the learned basis, the one written with a table "
                 f"of its own), got {rbf.get('basis')!r}")  # fmt: skip
        return
    if _fields(where, rbf, {"basis", *NETS}, p, {"leakage"}):
        if "leakage" in rbf:
            _number(f"{where}.leakage", rbf["leakage"], p, open_=False)
        for net in NETS:
            if _fields(f"{where}.{net}", rbf.get(net), {"gamma"}, p):
                if "gamma" in rbf[net]:
                    _vec(f"{where}.{net}.gamma", rbf[net]["gamma"], 2, p)
    m = c.get("mlp")
    where = f"{source}.controller.mlp"
    if m is None:
        p.append(f"{where}: missing field (controller.rbf.basis = 'mlp')")
        return
    if not _fields(where, m, {"hidden", "nodes", "activation", "output", "weights"}, p):
        return
    hid, n = m.get("hidden"), m.get("nodes")
    is_int = lambda x: isinstance(x, int) and not isinstance(x, bool)  # noqa: E731
    if not (isinstance(hid, list) and hid and all(is_int(h) and h >= 1 for h in hid)):
        p.append(f"{where}.hidden: expected a non-empty list of integers >= 1, got {hid!r}")
        hid = None
    if not (is_int(n) and n >= 1):
        p.append(f"{where}.nodes: expected an integer >= 1, got {n!r}")
        n = None
    for k, allowed in (("activation", ACTIVATIONS), ("output", OUTPUTS)):
        if m.get(k) not in allowed:
            p.append(f"{where}.{k}: expected one of {list(allowed)}, got {m.get(k)!r}")
    if hid is not None and n is not None:
        _vec(f"{where}.weights", m["weights"], n_weights(NETS, hid, n), p, positive=False)


def load_gains(path: str | Path) -> dict:
    from ..io.files import read_bytes

    path = Path(path)
    data = read_bytes(path, "--gains")
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: invalid JSON: {e}") from None
    return validate_gains(doc, source=str(path))


def apply_gains(raw: dict, doc: dict) -> dict:
    """A copy of the raw config with the document's controller gains (and RBF structure)."""
    import copy

    raw = copy.deepcopy(raw)
    c = doc["controller"]
    ctrl = raw.setdefault("controller", {})
    kind = c["kind"]
    ctrl["kind"] = kind
    for g in kind_gains(kind):
        ctrl[g] = list(c[g])
    for k in ("sign", "anti_windup", "anti_windup_gain"):
        if k in c:
            ctrl[k] = c[k]
    # tuned.json always holds the sign's width; only a smooth sign reads it, so only then is it
    # written into the config (an exact sign's would be a notice the user never caused).
    if "sign_width" in c and c.get("sign") in SMOOTH_SIGNS:
        ctrl["sign_width"] = c["sign_width"]
    if _has_rbf(kind) and c["rbf"].get("basis") == "mlp":
        rbf = {"basis": "mlp"}
        for net in NETS:
            rbf[f"gamma_{net}"] = list(c["rbf"][net]["gamma"])
        if "leakage" in c["rbf"]:
            rbf["leakage"] = c["rbf"]["leakage"]
        ctrl["rbf"] = rbf
        ctrl["mlp"] = {k: c["mlp"][k] for k in ("hidden", "nodes", "activation", "output")}
        ctrl["mlp"]["weights"] = list(c["mlp"]["weights"])
    elif _has_rbf(kind):
        rbf = {"basis": c["rbf"]["basis"]} if "basis" in c["rbf"] else {}
        for net in NETS:
            rbf[f"centres_{net}"] = [list(r) for r in c["rbf"][net]["centres"]]
            rbf[f"width_{net}"] = list(c["rbf"][net]["widths"])
            rbf[f"gamma_{net}"] = list(c["rbf"][net]["gamma"])
        if "leakage" in c["rbf"]:
            rbf["leakage"] = c["rbf"]["leakage"]
        ctrl["rbf"] = rbf
    if "flight" in doc:  # a free base's flight controller (a prescribed base refuses [flight])
        fl = raw.setdefault("flight", {})
        fl.update({k: (list(v) if isinstance(v, list) else v) for k, v in doc["flight"].items()})
    return raw


def write_gains(path, doc) -> Path:
    from ..io.files import write_json

    validate_gains(doc)
    return write_json(path, doc)
