"""The TOML configuration: schema, defaults (the paper's section 7.2), validation and resolution.

A configuration resolves to a *flat* dict ``{"section.key": value}`` in which every key the
scenario needs is explicit: numeric values are NumPy float64 arrays, the rest are strings, ints
and bools (structure: changing them recompiles). The flat dict is the configuration layer's own
form: ``config.build.params_from_config`` maps it onto the typed parameter tree that the layers
below see. Every problem found is reported with its key; an unknown key suggests the closest one.
"""

from __future__ import annotations

import copy
import difflib
from typing import Any

import numpy as np

from .._declare import NONNEG, Spec, resolve_declared, specs, subtables
from .._errors import ConfigError
from ..control.adaptive_rbf import PAPER_CENTRES, RBF_ALIASES, RBF_INPUTS, RBFParams
from ..control.flight import FLIGHT_KINDS
from ..control.kinds import CONTROLLER_KINDS
from ..control.mlp import MLPParams, n_weights
from ..control.reference import SineReference
from ..model.base import BASE_KINDS
from ..model.params import PLANT_CONFIG_KEYS, PlantParams
from ..model.plants import LC_RULE, LUMPED_P_RULE, TABLE2, lc_ok, lumped_p_ok
from ..sim.free_flight import PayloadStep, RotorParams, Wind
from ..sim.hardware import Actuator, Sensor
from ..sim.params import DisturbanceParams, InitialParams
from ..sim.simulate import SIM_CONFIG_KEYS, SimSettings
from .hardware import (
    check_hardware,
    plain_defaults,
    resolve_hardware,
)
from .presets import PRESETS, apply_preset
from .raw import belongs, flatten, load_toml, parse_override
from .values import check_value, shown

__all__ = [
    "belongs",
    "shown",
    "DEFAULT_CONFIG",
    "SCHEMA",
    "load_toml",
    "parse_override",
    "apply_override",
    "resolve",
    "validate_raw",
    "numeric_keys",
    "kind_specs",
    "key_spec",
    "key_unit",
    "suggest",
    "sim_settings",
    "raw_kind",
    "kind_defaults",
    "KIND_TABLES",
    "KIND_COMMON",
    "cfg_kinds",
    "TABLES",
    "table_specs",
]

#: The tables of a scenario and the modules that declare their keys (``[controller]`` is each
#: kind's own, :func:`kind_specs`); beside them the keys that are no field of the module.
TABLES = {
    "plant": PlantParams,
    "disturbance": DisturbanceParams,
    "reference": SineReference,
    "initial": InitialParams,
    "actuator": Actuator,
    "sensor": Sensor,
    "sim": SimSettings,
    "rotors": RotorParams,
    "wind": Wind,
    "payload_step": PayloadStep,
}
CONFIG_KEYS = {"plant": PLANT_CONFIG_KEYS, "sim": SIM_CONFIG_KEYS}
#: Tables that are absent unless given (the paper's ideal actuators and sensors): their keys'
#: defaults apply only when the table is there.
OPTIONAL_TABLES = ("actuator", "sensor")


def table_specs(table: str) -> dict[str, Spec]:
    """The keys of a (non-controller) table, by name: its module's declarations, then the
    table's keys that are no field of it."""
    return {**specs(TABLES[table]), **CONFIG_KEYS.get(table, {})}


#: The embedded defaults (the paper's section 7.2, docs/paper.md), read off the declarations: a
#: table a dict of its keys' plain defaults (an optional table empty; a derived default, or a
#: key without a value, is resolved by :func:`resolve`).
DEFAULT_CONFIG: dict[str, Any] = {
    t: {} if t in OPTIONAL_TABLES else plain_defaults(table_specs(t)) for t in TABLES
}


#: The tables whose kind key picks a parameter module of its own (``controller.kind``,
#: ``base.motion``): each table's registry.
KIND_TABLES = {"controller": CONTROLLER_KINDS, "base": BASE_KINDS, "flight": FLIGHT_KINDS}


def _kind_key(reg, doc: str) -> Spec:
    return Spec("str", choices=tuple(reg), numeric=False, default=reg.default, doc=doc)


#: The keys every kind of a kind table has beside its own: the kind key first; the controller's
#: control rate (the simulation's, :class:`~ara_jax.sim.SimSettings`).
KIND_COMMON = {
    "controller": {
        "kind": _kind_key(CONTROLLER_KINDS, "the controller (each kind's keys below name it)"),
        "control_rate_hz": Spec("float", numeric=False, unit="Hz", default=0.0,
                                doc="0: continuous control; else sampled, zero-order hold",
                                **NONNEG),
    },
    "base": {
        "motion": _kind_key(BASE_KINDS, "the body: fixed, a prescribed hover, or free "
                                        "(the whole robot in flight: [rotors], [flight])"),
        "preset": Spec("str", choices=tuple(PRESETS), numeric=False, default=None,
                       default_text="none",
                       doc="a whole free-flying robot the other keys default to "
                           "(docs/free_flight.md §9)"),
    },
    "flight": {
        "kind": _kind_key(FLIGHT_KINDS, "a free base's flight controller"),
        "rate_hz": Spec("float", numeric=False, unit="Hz", default=0.0,
                        doc="0: continuous; else sampled, zero-order hold", **NONNEG),
    },
}  # fmt: skip


def kind_specs(kind: str, table: str = "controller") -> dict[str, Spec]:
    """The keys of kind ``kind`` of a kind table (the controller's by default; its subtables'
    aside), by full key: the table's common keys, then the kind's own."""
    own = specs(KIND_TABLES[table][kind])
    return {f"{table}.{k}": f for k, f in {**KIND_COMMON[table], **own}.items()}


def cfg_kinds(cfg: dict) -> dict[str, str]:
    """The kind of every kind table of a resolved config (``{"controller": "pid", ...}``)."""
    return {t: cfg[f"{t}.{reg.key}"] for t, reg in KIND_TABLES.items() if f"{t}.{reg.key}" in cfg}


def _rbf_specs() -> dict[str, Spec]:
    both = {**{k: f for k, f in RBF_ALIASES.items() if not f.tune_only}, **specs(RBFParams)}
    return {f"controller.rbf.{k}": f for k, f in both.items()}


def _mlp_specs() -> dict[str, Spec]:
    return {f"controller.mlp.{k}": f for k, f in specs(MLPParams).items()}


def kind_defaults(kind: str, table: str = "controller") -> dict[str, Any]:
    """A kind's table as the embedded defaults give it (TOML values; the derived defaults and
    the keys without a value left out)."""
    out = plain_defaults({k.split(".", 1)[1]: f for k, f in kind_specs(kind, table).items()})
    if "rbf" in subtables(KIND_TABLES[table][kind]):
        out["rbf"] = plain_defaults({k.rsplit(".", 1)[1]: f for k, f in _rbf_specs().items()})
    return out


for _t, _reg in KIND_TABLES.items():
    DEFAULT_CONFIG[_t] = kind_defaults(_reg.default, _t)


_PLANT_FIELDS = table_specs("plant")

SCHEMA: dict[str, Spec] = {f"plant.{k}": f for k, f in _PLANT_FIELDS.items()}
#: Every kind's keys of each kind table (a key of several kinds: its first declaration; what a
#: key accepts under a given kind is :func:`key_spec`'s), the networks' and the model's.
for _t, _reg in KIND_TABLES.items():
    for _kind in _reg:
        for _k, _f in kind_specs(_kind, _t).items():
            SCHEMA.setdefault(_k, _f)
SCHEMA.update(_rbf_specs())
SCHEMA.update(_mlp_specs())
SCHEMA.update({f"controller.model.{k}": f for k, f in _PLANT_FIELDS.items()})
for _t in TABLES:
    if _t != "plant":
        SCHEMA.update({f"{_t}.{k}": f for k, f in table_specs(_t).items()})

#: The physical unit of each numeric key outside [controller] that has one (sweep axes, plots,
#: manifest.json), from the declarations; a controller key's unit is its kind's (:func:`key_unit`).
UNITS: dict[str, str] = {
    k: f.unit
    for k, f in SCHEMA.items()
    if f.unit and not (k.split(".")[0] in KIND_TABLES and not k.startswith("controller.model."))
}


def key_spec(key: str, kind: str | dict | None = None) -> Spec | None:
    """The declaration of a key (``controller.Kp`` as the kind in use declares it, if it does;
    else the first kind's), or None for an unknown key. ``kind``: the controller's kind, or the
    kind of each kind table (``{"controller": "pid", "base": "hover"}``)."""
    kinds = {"controller": kind} if isinstance(kind, str) else (kind or {})
    table = key.split(".", 1)[0]
    if kinds.get(table) in KIND_TABLES.get(table, ()):
        own = kind_specs(kinds[table], table).get(key)
        if own is not None:
            return own
    return SCHEMA.get(key)


def key_unit(key: str, kind: str | dict | None = None) -> str:
    """The unit of a config key (``plant.payload_mass`` -> ``kg``; an indexed key such as
    ``disturbance.coulomb[1]`` has its vector's unit; a controller key its kind's, ``kind``
    given); "" where it has none or none is known."""
    key = key.split("[", 1)[0]
    if key in UNITS:
        return UNITS[key]
    f = key_spec(key, kind)
    return f.unit if f is not None else ""


#: Tables whose contents other modules validate (sweeps, tuning).
EXTERNAL_TABLES = ("sweep", "tune")


# --------------------------------------------------------------------------- raw handling
def apply_override(raw: dict, key: str, value: Any) -> dict:
    """Set ``key`` (dotted, optionally ``name[i]``) in a copy of the raw nested config."""
    raw = copy.deepcopy(raw)
    index = None
    if key.endswith("]") and "[" in key:
        key, idx = key[:-1].split("[", 1)
        try:
            index = int(idx)
        except ValueError:
            raise ConfigError(f"--set {key}[{idx}]: expected an integer index") from None
    parts = key.split(".")
    node = raw
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {key}: {p} is not a table")
    if index is None:
        node[parts[-1]] = value
    else:
        current = node.get(parts[-1])
        if current is None:
            current = _default_value(key)
        if not isinstance(current, list):
            raise ConfigError(f"--set {key}[{index}]: {key} is not a list")
        if not 0 <= index < len(current):
            raise ConfigError(
                f"--set {key}[{index}]: index out of range ({key} has {len(current)} "
                f"elements, indices 0..{len(current) - 1})"
            )
        current = list(current)
        current[index] = value
        node[parts[-1]] = current
    return raw


def _default_value(key: str):
    node: Any = DEFAULT_CONFIG
    for p in key.split("."):
        if not isinstance(node, dict) or p not in node:
            return None
        node = node[p]
    return copy.deepcopy(node)


def suggest(key: str, choices=None, prefix: str = "") -> str:
    """``"; did you mean X?"`` for the name closest to ``key`` among ``choices`` (default: the
    config's keys), written with ``prefix`` (``"tune."`` for the keys of a table), or ``""``.
    The one suggestion of every message (config keys, tables, [sweep], [tune], tune.params)."""
    pool = list(SCHEMA) if choices is None else sorted(choices)
    close = difflib.get_close_matches(key, pool, n=1, cutoff=0.6)
    if not close:
        # Compare the last component within the same table too (kp -> Kp).
        table, _, name = key.rpartition(".")
        same = [k for k in pool if k.rpartition(".")[0] == table]
        names = {k.rpartition(".")[2].lower(): k for k in same}
        if name.lower() in names:
            close = [names[name.lower()]]
        else:
            close = difflib.get_close_matches(key, same, n=1, cutoff=0.4)
    return f"; did you mean {prefix}{close[0]}?" if close else ""


def validate_raw(raw: dict) -> tuple[dict[str, Any], list[str]]:
    """Check every key of a raw (nested) config; return the normalised flat values and problems."""
    problems: list[str] = []
    values: dict[str, Any] = {}
    if not isinstance(raw, dict):
        return values, ["config: expected a TOML table"]
    for top in raw:
        if top in EXTERNAL_TABLES:
            continue
        if top not in DEFAULT_CONFIG:
            tables = sorted({*DEFAULT_CONFIG, *EXTERNAL_TABLES})
            close = difflib.get_close_matches(top, tables, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]}?" if close else f"; the tables: {', '.join(tables)}"
            problems.append(f"{top}: unknown table{hint}")
            continue
    flat = flatten({k: v for k, v in raw.items() if k not in EXTERNAL_TABLES})
    kinds = {t: raw_kind(raw, t) for t in KIND_TABLES}
    for key, v in flat.items():
        if key.split(".")[0] not in DEFAULT_CONFIG:
            continue
        f = key_spec(key, kinds)
        if f is None:
            if isinstance(v, dict):
                problems.append(f"{key}: unknown table{suggest(key)}")
            else:
                problems.append(f"{key}: unknown key{suggest(key)}")
            continue
        nv = check_value(key, f, v, problems)
        if nv is not None:
            values[key] = nv
    return values, problems


def numeric_keys() -> list[str]:
    """Keys whose values are traced (a sweep may vary them without recompiling)."""
    return [k for k, f in SCHEMA.items() if f.numeric]


def raw_kind(raw: dict, table: str = "controller") -> str:
    """The kind of a kind table (the controller's by default) a raw config runs: its own, if it
    names a known one, else the default."""
    reg = KIND_TABLES[table]
    c = raw.get(table) if isinstance(raw, dict) else None
    kind = c.get(reg.key, reg.default) if isinstance(c, dict) else reg.default
    return kind if kind in reg else reg.default


def _resolve_kind(table: str, values: dict, out: dict, problems: list[str]):
    """A kind table of the kind the config names: each declared key as given or its default (a
    derived one from the others), then the kind's own check. Keys of other kinds are checked
    (``validate_raw``) but not resolved. Returns the kind's module."""
    reg = KIND_TABLES[table]
    kind = values.get(f"{table}.{reg.key}", reg.default)
    cls = reg[kind]
    own = {k.split(".", 1)[1]: f for k, f in kind_specs(kind, table).items()}
    fields = resolve_declared(own, table, values)
    out.update({f"{table}.{k}": v for k, v in fields.items()})
    if not problems:
        problems += cls.problems(fields, out)
    return cls


def _resolve_controller(values: dict, out: dict, problems: list[str]) -> None:
    """``[controller]`` of the kind the config names (:func:`_resolve_kind`), and the model
    and the networks where the kind has them."""
    cls = _resolve_kind("controller", values, out, problems)
    has = subtables(cls)
    given_model = any(k.startswith("controller.model.") for k in values)
    if given_model:  # checked whoever reads it; kept where the kind has a model
        model_default = values.get("controller.model.model", out["plant.model"])
        model = _resolve_plant(values, "controller.model", problems, model_default)
        if "model" in has:
            out.update(model)
    out["controller.has_model"] = given_model and "model" in has
    if "rbf" in has:
        out.update(_resolve_rbf(values, problems))
    out["controller.has_mlp"] = "mlp" in has and out.get("controller.rbf.basis") == "mlp"
    if out["controller.has_mlp"]:
        out.update(_resolve_mlp(values, problems))


# --------------------------------------------------------------------------- resolution
def _plant_defaults(model: str, preset: str | None, prefix: str, problems: list[str]):
    from ..model.presets import G_PAPER, P_7_2, table2_lumped_p

    if preset is None:
        preset = "paper_7_2" if model == "lumped" else "table2"
    if model == "physical":
        if preset == "paper_7_2":
            problems.append(
                f"{prefix}.preset: 'paper_7_2' is a lumped plant; use {prefix}.model = 'lumped'"
            )
            preset = "table2"
        return preset, {
            **{k: np.full(2, TABLE2[k]) for k in ("m", "l", "w", "h")},
            "lc": None,
            "g": G_PAPER,
            "mount": np.zeros(3),
            "payload_mass": 0.0,
        }
    if preset == "table2":
        p = table2_lumped_p()
    else:
        p = np.asarray(P_7_2, dtype=np.float64)
    return preset, {
        "p": p,
        "l": np.array([1.0, 1.0]),
        "g": G_PAPER,
        "payload_mass": 0.0,
        "payload_izz": 0.0,
    }


def _resolve_plant(values: dict, prefix: str, problems: list[str], model_default: str) -> dict:
    model = values.get(f"{prefix}.model", model_default)
    preset, fields = _plant_defaults(model, values.get(f"{prefix}.preset"), prefix, problems)
    out = {f"{prefix}.model": model, f"{prefix}.preset": preset}
    for k, default in fields.items():
        out[f"{prefix}.{k}"] = values.get(f"{prefix}.{k}", default)
    allowed = set(fields) | {"model", "preset"}
    for k in _PLANT_FIELDS:
        if k not in allowed and f"{prefix}.{k}" in values:
            problems.append(f"{prefix}.{k}: not a field of a {model} plant")
    if model == "physical":
        if out[f"{prefix}.lc"] is None:
            out[f"{prefix}.lc"] = np.asarray(out[f"{prefix}.l"]) / 2.0
        lc, l = np.asarray(out[f"{prefix}.lc"]), np.asarray(out[f"{prefix}.l"])
        if not lc_ok(lc, l):
            problems.append(f"{prefix}.lc: expected {LC_RULE}, got {lc.tolist()}")
    else:
        p = np.asarray(out[f"{prefix}.p"])
        if not lumped_p_ok(p):
            problems.append(f"{prefix}.p: expected {LUMPED_P_RULE}, got {p.tolist()}")
    return out


def _resolve_rbf(values: dict, problems: list[str]) -> dict:
    out = {}
    rbf = _rbf_specs()
    base_c = values.get("controller.rbf.centres", np.asarray(PAPER_CENTRES))
    base_w = values.get("controller.rbf.width", rbf["controller.rbf.width"].default)
    for net, n_in in RBF_INPUTS.items():
        key = f"controller.rbf.centres_{net}"
        c = values.get(key, base_c)
        src = key if key in values else "controller.rbf.centres"
        c = np.asarray(c, dtype=np.float64)
        if c.ndim == 1:
            c = np.broadcast_to(c[None, :], (n_in, c.shape[0])).copy()
        elif c.shape[0] != n_in:
            problems.append(f"{src}: expected {n_in} rows (one per input of the {net} network)")
            continue
        nodes = c.shape[1]
        out[key] = c
        wkey = f"controller.rbf.width_{net}"
        w = values.get(wkey, base_w)
        wsrc = wkey if wkey in values else "controller.rbf.width"
        w = np.asarray(w, dtype=np.float64)
        if w.ndim == 0:
            w = np.full((nodes,), float(w))
        elif w.shape != (nodes,):
            problems.append(f"{wsrc}: expected a number or {nodes} values (one per node)")
            continue
        out[wkey] = w
        gkey = f"controller.rbf.gamma_{net}"
        g = np.asarray(values.get(gkey, rbf[gkey].default))
        if g.ndim == 0:
            g = np.full((2,), float(g))
        elif g.shape != (2,):
            problems.append(f"{gkey}: expected a number or 2 values (one per joint)")
            continue
        out[gkey] = g
    if "controller.rbf.nodes" in values:
        n = values["controller.rbf.nodes"]
        nmax = min(v.shape[1] for k, v in out.items() if "centres_" in k) if out else 0
        if n > nmax:
            problems.append(f"controller.rbf.nodes: expected at most {nmax} (the centres given)")
        out["controller.rbf.nodes"] = float(n)
    out["controller.rbf.leakage"] = values.get("controller.rbf.leakage")
    out["controller.rbf.basis"] = values.get("controller.rbf.basis", "gaussian")
    return out


def _resolve_mlp(values: dict, problems: list[str]) -> dict:
    """``[controller.mlp]``: each key as given or its default, the weights last (drawn from the
    seed unless given), checked against the structure's length."""
    fields = resolve_declared(specs(MLPParams), "controller.mlp", values)
    P = n_weights(RBF_INPUTS, fields["hidden"], fields["nodes"])
    w = np.asarray(fields["weights"], np.float64)
    if w.shape != (P,):
        problems.append(
            f"controller.mlp.weights: expected {P} numbers (hidden {list(fields['hidden'])}, "
            f"nodes {fields['nodes']}, the networks' inputs {list(RBF_INPUTS.values())}), "
            f"got {w.size}"
        )
    fields["weights"] = w
    return {f"controller.mlp.{k}": v for k, v in fields.items()}


def resolve(raw: dict) -> dict[str, Any]:
    """Validate a raw nested config and return the flat, fully explicit config.

    Raises :class:`ConfigError` listing every problem, each naming its key.
    """
    raw = apply_preset(raw)  # a whole robot's values under the config's own
    values, problems = validate_raw(raw)
    d = DEFAULT_CONFIG
    out: dict[str, Any] = {}
    out.update(_resolve_plant(values, "plant", problems, d["plant"]["model"]))
    resolve_hardware(raw, values, out)
    for table in ("disturbance", "reference", "initial", "sim"):
        for k, default in d[table].items():
            if isinstance(default, dict):
                continue
            key = f"{table}.{k}"
            v = values.get(key, default)
            if isinstance(v, list):
                v = np.asarray(v, dtype=np.float64)
            out[key] = v
    _resolve_precision(values, out, problems)
    _resolve_controller(values, out, problems)
    _resolve_kind("base", values, out, problems)
    from .free import resolve_free

    resolve_free(raw, values, out, problems, _resolve_kind)
    # Cross-field checks on the simulation settings.
    if not problems:
        check_hardware(out, problems)
    if not problems:
        from ..sim.simulate import SimSettings

        try:
            sim_settings(out, SimSettings)
        except ValueError as e:
            problems.append(str(e))
    if problems:
        raise ConfigError(problems)
    return out


def _resolve_precision(values: dict, out: dict, problems: list[str]) -> None:
    """``sim.x64`` is the old spelling of ``sim.precision = "float64"``: ``true`` selects it (and
    conflicts with any other precision given beside it); ``false`` leaves the precision as it is.
    The resolved config keeps ``sim.x64`` as the derived flag ``precision == "float64"``."""
    if values.get("sim.x64"):
        given = values.get("sim.precision")
        if given is not None and given != "float64":
            problems.append(
                f"sim.x64: true means sim.precision = 'float64', but sim.precision = {given!r} "
                "is given too; keep one (sim.precision)"
            )
        else:
            out["sim.precision"] = "float64"
    out["sim.x64"] = out["sim.precision"] == "float64"


def sim_settings(cfg: dict, cls=None):
    """The static :class:`~ara_jax.sim.SimSettings` of a resolved config."""
    if cls is None:
        from ..sim.simulate import SimSettings as cls
    return cls(
        t_final=float(cfg["sim.t_final"]),
        dt=float(cfg["sim.dt"]),
        solver=str(cfg["sim.solver"]),
        save_dt=float(cfg["sim.save_dt"]),
        settle_time=float(cfg["sim.settle_time"]),
        control_rate_hz=float(cfg["controller.control_rate_hz"]),
        flight_rate_hz=float(cfg.get("flight.rate_hz", 0.0)),
        q_bound=float(cfg["sim.q_bound"]),
        dq_bound=float(cfg["sim.dq_bound"]),
        tilt_bound=float(cfg["sim.tilt_bound"]),
        position_bound=float(cfg["sim.position_bound"]),
        rtol=float(cfg["sim.rtol"]),
        atol=float(cfg["sim.atol"]),
        precision=str(cfg["sim.precision"]),
    )
