"""Loading a config: a file, ``--set`` overrides and a gains file, checked and resolved, with
notices for what the chosen options leave unread. Running it is the app's
(``ara_jax.app.run.run``)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .._declare import MISSING, specs, subtables
from .._errors import AraNotice, ConfigError
from ..control.sign import SMOOTH_SIGNS
from ..sim.simulate import (
    precision_dtype,
)
from .free import FREE_TABLES, key_readers
from .gains import apply_gains, load_gains
from .hardware import SENSOR_DEFAULTS
from .presets import apply_preset
from .raw import flatten
from .schema import (
    DEFAULT_CONFIG,
    KIND_TABLES,
    SCHEMA,
    apply_override,
    belongs,
    key_spec,
    load_toml,
    parse_override,
    raw_kind,
    resolve,
    suggest,
)

__all__ = [
    "load_config",
    "overlay_overrides",
    "load_raw",
    "config_dtype",
]


def _run_values(raw: dict, key: str) -> set:
    """The values of a structural key that a config runs: its own (or the default) and, where a
    sweep makes it a structural axis, every value of the axis."""
    section, name = key.split(".")
    if section in KIND_TABLES:
        f = key_spec(key, {section: raw_kind(raw, section)})
        default = None if f is None or f.default is MISSING else f.default
    else:
        default = DEFAULT_CONFIG[section].get(name, SENSOR_DEFAULTS.get(name))
    values = {raw.get(section, {}).get(name, default)}
    sweep = raw.get("sweep")
    axes = sweep.get("axes") if isinstance(sweep, dict) else None
    axis = axes.get(key) if isinstance(axes, dict) else None
    listed = axis.get("values") if isinstance(axis, dict) else None
    if isinstance(listed, list):
        values |= {v for v in listed if isinstance(v, str)}
    return values


def _kind_keys() -> dict[str, tuple[str, str, tuple[str, ...]]]:
    """The keys (or tables) of a kind table that not every kind reads: ``prefix -> (the kind
    key, the kinds that read it)``, from the kinds' declarations."""
    out = {}
    for table, reg in KIND_TABLES.items():
        names: dict[str, list[str]] = {}
        for kind, cls in reg.items():
            for name in (*specs(cls), *subtables(cls)):
                names.setdefault(name, []).append(kind)
        for n, kinds in names.items():
            if len(kinds) < len(reg):
                out[f"{table}.{n}"] = (f"{table}.{reg.key}", tuple(kinds))
    return out


#: Keys (or tables) that only some kinds read: ``prefix -> (the kind key, the kinds that read
#: it)``.
KIND_KEYS = _kind_keys()


def _basis(raw: dict) -> str:
    """The basis a raw config's networks use (``controller.rbf.basis``, else the Gaussians)."""
    c = raw.get("controller") if isinstance(raw, dict) else None
    rbf = c.get("rbf") if isinstance(c, dict) else None
    return rbf.get("basis", "gaussian") if isinstance(rbf, dict) else "gaussian"


def _unused(raw: dict, key: str) -> tuple[str, str | bool] | None:
    """Why the options of ``raw`` leave ``key`` unread, and the kind key (``controller.kind``,
    ``base.motion``) when the key belongs to another kind (else False); None when some run of
    the config reads it."""
    kinds = key_readers(key)
    if kinds is not None and not key.startswith("flight"):  # [flight] elsewhere is an error
        motions = _run_values(raw, "base.motion")
        if not motions & set(kinds):
            said = " or ".join(repr(k) for k in sorted(motions))
            who = " or ".join(repr(k) for k in kinds)
            return f"only base.motion = {who} reads it, and base.motion is {said}", "base.motion"
    for prefix, (kind_key, readers) in KIND_KEYS.items():
        if not belongs(key, prefix):
            continue
        kinds = _run_values(raw, kind_key)
        if not kinds & set(readers):
            said = " or ".join(repr(k) for k in sorted(kinds))
            who = " or ".join(repr(k) for k in readers)
            return f"only {kind_key} = {who} reads it, and {kind_key} is {said}", kind_key
    basis = _basis(raw)
    if belongs(key, "controller.mlp") and basis != "mlp":
        return "only controller.rbf.basis = 'mlp' reads it", False
    if basis == "mlp" and key.split(".")[:2] == ["controller", "rbf"]:
        if key.split(".")[-1].startswith(("centres", "width", "nodes")):
            return "the mlp basis (controller.rbf.basis) has no centres, widths or nodes", False
    if basis == "mlp" and key.startswith("controller.mlp.") and key.split(".")[-1] in (
        "seed", "init_scale",
    ) and "weights" in (raw.get("controller", {}).get("mlp") or {}):  # fmt: skip
        return "controller.mlp.weights is given: no weights are drawn", False
    for section in ("controller", "disturbance"):
        if key == f"{section}.sign_width":
            signs = _run_values(raw, f"{section}.sign")
            if not signs & set(SMOOTH_SIGNS):
                return f"only a smooth {section}.sign (sat, tanh) reads it", False
    if key == "controller.anti_windup_gain":
        if "back_calculation" not in _run_values(raw, "controller.anti_windup"):
            return "only controller.anti_windup = 'back_calculation' reads it", False
    if key == "controller.anti_windup" and _run_values(raw, key) != {"none"}:
        act = raw.get("actuator", {})
        if not (isinstance(act, dict) and ("tau_max" in act or "rate_max" in act)):
            return "without actuator.tau_max or actuator.rate_max nothing limits the torque", False
    if key in ("sensor.dq_noise_std", "sensor.dq_filter_hz"):
        wanted = "measured" if key == "sensor.dq_noise_std" else "difference"
        if wanted not in _run_values(raw, "sensor.dq_estimate"):
            return f"only sensor.dq_estimate = {wanted!r} reads it", False
    return None


def _given_keys(raw: dict) -> list[str]:
    """The dotted keys a raw config sets (tables of the schema flattened, [sweep]/[tune] left
    out)."""
    out = []

    def walk(d, prefix):
        for k, v in d.items():
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict) and key not in SCHEMA:
                walk(v, key)
            else:
                out.append(key)

    walk({k: v for k, v in raw.items() if k not in ("sweep", "tune")}, "")
    return out


def _unused_tables(keys: list[str]) -> dict[str, list[str]]:
    """Group unused keys by the KIND_KEYS table they fall in, so a table is one notice."""
    groups: dict[str, list[str]] = {}
    for key in keys:
        prefixes = (*KIND_KEYS, *FREE_TABLES)
        table = next((p for p in prefixes if belongs(key, p) and p != key), key)
        groups.setdefault(table, []).append(key)
    return groups


def load_raw(path: str | Path | None = None, overrides: Sequence = (), gains=None) -> dict:
    """The raw nested config from a TOML file (or the defaults), ``--set`` overrides and gains.
    An override is ``"key=value"`` (TOML syntax) or a parsed ``(key, value)``.

    A ``--set`` of a key that belongs to a controller kind the config does not run is an
    error; a key that the chosen options leave unread (in the file, or a ``--set`` of another
    option's setting) is a notice (``AraNotice``)."""
    raw = load_toml(path) if path else {}
    problems = []
    config_keys = []  # the config keys the overrides set, checked once all are applied
    for text in overrides:
        key, value = parse_override(text) if isinstance(text, str) else text
        base_key = key.split("[", 1)[0]
        if base_key.split(".")[0] in ("sweep", "tune"):
            raw = apply_override(raw, key, value)
            continue
        if base_key not in SCHEMA:
            problems.append(f"{base_key}: unknown key{suggest(base_key)}")
            continue
        raw = apply_override(raw, key, value)
        config_keys.append(base_key)
    # The keys a run reads are those of the config with its preset's values under it.
    view = apply_preset(raw)
    for key in config_keys:
        why = _unused(view, key)
        if why and why[1]:
            problems.append(f"{key}: {why[0]} (set {why[1]} too, or drop this --set)")
    if problems:
        raise ConfigError(problems)
    kind = raw_kind(raw)
    if gains is not None:
        doc = load_gains(gains) if not isinstance(gains, dict) else gains
        new_kind = doc["controller"]["kind"]
        if new_kind != kind:
            warnings.warn(
                f"--gains: the gains are of controller.kind {new_kind!r}, which replaces the "
                f"config's {kind!r}",
                AraNotice,
                stacklevel=2,
            )
        raw = apply_gains(raw, doc)
    given = [k for k in _given_keys(raw) if k in SCHEMA or k.split(".")[0] == "controller"]
    unused = {}
    view = apply_preset(raw)
    for key in given:
        why = _unused(view, key)
        if why:
            unused[key] = why[0]
    for table, keys in _unused_tables(list(unused)).items():
        warnings.warn(f"{table}: unused, {unused[keys[0]]}", AraNotice, stacklevel=2)
    return raw


def overlay_overrides(paths: Sequence[str | Path]) -> list[tuple[str, Any]]:
    """The ``(key, value)`` overrides of config overlays (``--overlay FILE``, repeatable: a
    TOML file of config tables, e.g. the identified.toml of ``ara-jax identify``), in order:
    each sets its keys as ``--set`` would (applied before the ``--set`` given, so those win).
    An overlay's key that is no config key is an error naming the file."""
    out, problems = [], []
    for path in paths:
        for key, value in flatten(load_toml(path, "--overlay")).items():
            if key not in SCHEMA:
                problems.append(f"{path}: {key}: unknown key{suggest(key)}")
                continue
            out.append((key, value))
    if problems:
        raise ConfigError(problems)
    return out


def load_config(path=None, overrides: Sequence[str] = (), gains=None) -> dict:
    """Resolve a config: file (or the embedded defaults), overrides, then tuned gains."""
    return resolve(load_raw(path, overrides, gains))


def config_dtype(cfg: dict):
    """The dtype a config's arrays are built in: float64 at ``sim.precision = "float64"``, else
    float32 (x64 is enabled once, when ``ara_jax`` is imported; nothing here changes it)."""
    return precision_dtype(cfg["sim.precision"])
