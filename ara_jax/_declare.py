"""Declared parameters: a field of a parameter module carries what the configuration needs.

A kind (a controller, a metric, later a base or a hardware table) is one module: its parameters
are an ``eqx.Module`` whose fields are made by :func:`param` (a numeric leaf) or :func:`choice`
(a structural string, a static field), each with a :class:`Spec`: its TOML form, bounds, unit,
default, a one-line doc, whether a sweep may vary it and how the tuner parametrises it. The
configuration layer reads these declarations (:func:`specs`) for validation, defaults, units,
docs/config.md, "did you mean", the notices for keys a kind does not read, the gains file and the
tunable keys; nothing else lists them.

The leaves are given by the configuration (or by whoever builds the module); a declared default is
the configuration's, in TOML terms, not a dataclass default.
"""

from __future__ import annotations

import collections.abc
import copy
import dataclasses
import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import numpy as np

__all__ = [
    "Spec",
    "Derived",
    "KindRegistry",
    "param",
    "choice",
    "setting",
    "subtable",
    "structure",
    "specs",
    "subtables",
    "resolve_declared",
    "MISSING",
    "POS",
    "NONNEG",
]


class _Missing:
    """The default of a key that has no default value (its ``default_text`` says why)."""

    def __repr__(self):
        return "MISSING"


MISSING = _Missing()


@dataclasses.dataclass(frozen=True)
class Derived:
    """A default computed from the other resolved values of the same table: ``words`` says it
    in docs/config.md (``"2 sqrt(Kp)"``); ``fn(values)`` gets the table's resolved values by
    field name and returns the value."""

    words: str
    fn: Callable[[dict], Any]


@dataclasses.dataclass(frozen=True)
class Spec:
    """What a key accepts and means.

    ``kind``: str | bool | int | ints | float | vec | scalar_or_vec | centres | inertia |
    points | per_rotor | weights (the TOML form);
    ``n`` a vec's length; ``choices`` a str's; ``lo`` a bound (exclusive with ``lo_open``);
    ``numeric``: a traced value (a sweep may vary it without recompiling); ``unit``; ``doc``;
    ``default`` (TOML terms, a :class:`Derived`, or MISSING: the key has no default value, said
    by ``default_text``); ``tunable``: how ``tune.params`` parametrises it (``"log"``,
    ``"log_mean"``, ``"centres"``...; None: not tunable) with ``tune_doc``; ``gain``: written to
    tuned.json as one of the controller's gains; ``tune_only``: a tuned parameter that is no
    configuration key (the RBF centre scale).
    """

    kind: str
    n: int | None = None
    choices: tuple[str, ...] | None = None
    lo: float | None = None
    lo_open: bool = False
    numeric: bool = True
    doc: str = ""
    unit: str = ""
    default: Any = MISSING
    default_text: str = ""
    tunable: str | None = None
    tune_doc: str = ""
    gain: bool = False
    tune_only: bool = False  # a tuned parameter that is no key of its own (a centre scale)

    def expected(self) -> str:
        """What the key accepts, in words (every error message about it says this)."""
        if self.kind == "str":
            return "one of " + ", ".join(repr(c) for c in self.choices or ())
        if self.kind == "bool":
            return "true or false"
        rng = ""
        if self.lo is not None:
            rng = f" {'>' if self.lo_open else '>='} {self.lo:g}"
        if self.kind == "int":
            return f"an integer{rng}"
        if self.kind == "ints":
            return f"a non-empty list of integers{rng}"
        if self.kind == "weights":
            return "a list of finite numbers (the flat weights)"
        if self.kind == "float":
            return f"a finite number{rng}"
        if self.kind == "vec":
            return f"{self.n} finite numbers{rng} (or one number for all)"
        if self.kind == "scalar_or_vec":
            return f"a finite number{rng} or one per node"
        if self.kind == "centres":
            return "a list of finite numbers (one per node) or a list of lists (inputs x nodes)"
        if self.kind == "inertia":
            return f"3 principal values{rng} or a symmetric 3x3 list of lists"
        if self.kind == "points":
            return "a list of [x, y, z] points (finite numbers), one per rotor"
        if self.kind == "per_rotor":
            return f"a finite number{rng} or one per rotor"
        return self.kind

    def in_range(self, x: float) -> bool:
        if not math.isfinite(x):
            return False
        if self.lo is None:
            return True
        return x > self.lo if self.lo_open else x >= self.lo


POS = dict(lo=0.0, lo_open=True)
NONNEG = dict(lo=0.0)


def param(kind: str = "vec", n: int | None = 2, *, optional: bool = False, **spec) -> Any:
    """A numeric leaf of a parameter module, with its :class:`Spec` (keywords as Spec's).
    ``optional``: the leaf may be None (absent structurally: no leakage, no lag)."""
    s = Spec(kind=kind, n=n if kind == "vec" else None, **spec)
    if optional:
        return eqx.field(default=None, kw_only=True, metadata={"spec": s})
    return eqx.field(kw_only=True, metadata={"spec": s})


def choice(choices, default: str, **spec) -> Any:
    """A structural string of a parameter module (a static field: it changes the program).
    ``choices``: the names, or a :class:`KindRegistry`, whose names are read when asked (a kind
    registered later is a choice too)."""
    names = Names(choices) if isinstance(choices, KindRegistry) else tuple(choices)
    s = Spec(kind="str", choices=names, numeric=False, default=default, **spec)
    return eqx.field(static=True, default=default, kw_only=True, metadata={"spec": s})


def structure(kind: str, default, **spec) -> Any:
    """A structural key of a parameter module that is no string choice (a layer's widths, a
    node count, a seed): a static field (changing it recompiles), never traced."""
    s = Spec(kind=kind, numeric=False, default=default, **spec)
    return eqx.field(static=True, default=default, kw_only=True, metadata={"spec": s})


def subtable(module, doc: str = "") -> Any:
    """A field holding a table of its own (``controller.model``, ``controller.rbf``): the
    parameter module ``module``, or None where the configuration gives none."""
    return eqx.field(default=None, kw_only=True, metadata={"subtable": module, "doc": doc})


def setting(kind: str, default, **spec) -> Any:
    """A field of a static settings dataclass (``[sim]``: changing it recompiles), with its
    :class:`Spec` (never traced: ``numeric=False``)."""
    s = Spec(kind=kind, numeric=False, default=default, **spec)
    return dataclasses.field(default=default, metadata={"spec": s})


class KindRegistry(dict):
    """The kinds of a table whose kind key picks a parameter module of its own: ``[controller]``
    by ``kind``, ``[base]`` by ``motion``. Name -> module (its ``kind``), in registration order;
    ``table``, ``key`` and the ``default`` kind say where it lives in the configuration."""

    def __init__(self, table: str, key: str, default: str):
        super().__init__()
        self.table, self.key, self.default = table, key, default

    def register(self, cls):
        """Register a kind (a class decorator, once per kind) under ``cls.kind``."""
        if cls.kind in self:
            raise ValueError(f"{self.table}.{self.key} {cls.kind!r} is registered twice")
        self[cls.kind] = cls
        return cls

    def reads(self, kind: str, name: str) -> bool:
        """Whether kind ``kind`` has the field (or table) ``name``."""
        return name in specs(self[kind]) or name in subtables(self[kind])


class Names(collections.abc.Sequence):
    """The names of a :class:`KindRegistry` as a sequence, as they are when read: a choice over
    a registry offers every kind registered by then."""

    def __init__(self, registry: KindRegistry):
        self._registry = registry

    def __getitem__(self, i):
        return tuple(self._registry)[i]

    def __len__(self) -> int:
        return len(self._registry)

    def __contains__(self, name) -> bool:
        return name in self._registry

    def __repr__(self) -> str:
        return repr(tuple(self._registry))


def specs(cls) -> dict[str, Spec]:
    """The declared keys of a parameter module, by field name, in declaration order."""
    return {f.name: f.metadata["spec"] for f in dataclasses.fields(cls) if "spec" in f.metadata}


def subtables(cls) -> dict[str, Any]:
    """The fields of a parameter module that are tables of their own (``subtable`` metadata:
    the module of the table, read by the configuration), by field name."""
    return {
        f.name: f.metadata["subtable"] for f in dataclasses.fields(cls) if "subtable" in f.metadata
    }


def resolve_declared(fields: dict[str, Spec], prefix: str, values: dict) -> dict[str, Any]:
    """The keys ``fields`` (name -> :class:`Spec`) of the table ``prefix`` resolved, by name:
    each as given in ``values`` (flat, checked keys), else its default (copied; a TOML list as
    a float64 array; None where it has no value), a :class:`Derived` one last, from the others.
    """
    out, derived = {}, {}
    for name, f in fields.items():
        key = f"{prefix}.{name}"
        if key in values:
            v = values[key]
        elif isinstance(f.default, Derived):
            derived[name] = f.default
            continue
        else:
            v = None if f.default is MISSING else copy.deepcopy(f.default)
        out[name] = np.asarray(v, dtype=np.float64) if isinstance(v, list) else v
    for name, d in derived.items():
        out[name] = d.fn(out)
    return out
