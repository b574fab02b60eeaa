"""Sweep specification: ``[sweep]`` and ``[sweep.axes]`` in the scenario's TOML.

::

    [sweep]
    mode = "grid"            # Cartesian product of the axes | "random": samples from their ranges
    samples = 1000           # random mode
    seed = 0
    chunk_size = 1024        # scenarios per compiled call
    save_trajectories = 4    # how many scenarios keep their full trajectories

    [sweep.axes]
    "plant.payload_mass" = { start = 0.0, stop = 2.0, num = 9 }
    "disturbance.coulomb" = { values = [10.0, 20.0, 30.0, 40.0] }
    "controller.Kp[0]" = { start = 10.0, stop = 300.0, num = 5, log = true }

    [sweep.axes]                 # a structural axis: one compiled program per value
    "controller.kind" = { values = ["robust", "adaptive_rbf"] }

An axis names a numeric config key, whole (every element set to the value) or by index, or one
of the structural keys of ``STRUCTURAL_AXES`` with a list of its choices (every combination of
structural values runs the numeric scenarios, in one results.csv with a column per key). Aliases
reach the expanded RBF keys: ``controller.rbf.width`` sets every network's widths,
``controller.rbf.centres[i]`` node i's centre on every input of every network,
``controller.rbf.nodes`` the active node count (a mask over the configured maximum).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from typing import Any

import equinox as eqx
import numpy as np

from .._errors import ConfigError, Problems
from ..model.plants import LUMPED_P_RULE, lumped_p_ok
from ..sim.params import RBF_NETS, ScenarioParams
from .build import accessor, params_from_config
from .schema import SCHEMA, apply_override, cfg_kinds, key_spec, resolve, suggest

__all__ = [
    "Axis",
    "SweepSpec",
    "STRUCTURAL_AXES",
    "parse_sweep",
    "axis_targets",
    "config_hash",
    "sweep_axes",
    "sweep_base",
    "check_p_axes",
    "check_sweep",
]

#: Structural keys a sweep may vary: each combination of their values is compiled once.
STRUCTURAL_AXES = ("controller.kind", "controller.sign", "disturbance.sign", "sim.solver")

SWEEP_KEYS = {"mode", "samples", "seed", "chunk_size", "save_trajectories", "axes"}

# Aliases: axis base key -> resolved keys it sets (and how an index maps onto them).
ALIASES = {
    "controller.rbf.width": [f"controller.rbf.width_{n}" for n in RBF_NETS],
    "controller.rbf.centres": [f"controller.rbf.centres_{n}" for n in RBF_NETS],
}


@dataclasses.dataclass(frozen=True)
class Axis:
    """One axis: the config ``key`` (maybe ``name[i]``) and either ``values`` or a range."""

    key: str
    values: tuple[float, ...] | None = None
    start: float | None = None
    stop: float | None = None
    num: int | None = None
    log: bool = False
    choices: tuple[str, ...] | None = None  # a structural axis's values

    @property
    def base_key(self) -> str:
        return self.key.split("[", 1)[0]

    @property
    def index(self) -> int | None:
        if "[" not in self.key:
            return None
        return int(self.key[self.key.index("[") + 1 : -1])

    def span(self) -> tuple[float, float]:
        """The least and largest value the axis takes: its values' or its range's ends."""
        if self.values is not None:
            return float(min(self.values)), float(max(self.values))
        return float(self.start), float(self.stop)

    def grid(self) -> np.ndarray:
        if self.values is not None:
            return np.asarray(self.values, dtype=np.float64)
        if self.log:
            return np.geomspace(self.start, self.stop, self.num)
        return np.linspace(self.start, self.stop, self.num)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.values is not None:
            return rng.choice(np.asarray(self.values, dtype=np.float64), size=n)
        if self.log:
            return np.exp(rng.uniform(math.log(self.start), math.log(self.stop), n))
        return rng.uniform(self.start, self.stop, n)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    axes: tuple[Axis, ...]
    mode: str = "grid"
    samples: int = 0
    seed: int = 0
    chunk_size: int = 1024
    save_trajectories: int = 0
    structure: tuple[Axis, ...] = ()  # structural axes, outermost, in the order given

    @property
    def size(self) -> int:
        """Scenarios in all: the numeric ones times every combination of structural values."""
        return self.numeric_size * len(self.combinations())

    @property
    def numeric_size(self) -> int:
        if self.mode == "random":
            return self.samples
        return int(np.prod([len(a.grid()) for a in self.axes])) if self.axes else 1

    def combinations(self) -> list[tuple[str, ...]]:
        """Every combination of the structural axes' values, in C order ([()] without any)."""
        import itertools

        return list(itertools.product(*(a.choices for a in self.structure)))

    def numeric(self) -> SweepSpec:
        """The same sweep without its structural axes (what one combination runs)."""
        return dataclasses.replace(self, structure=())

    def values(self) -> np.ndarray:
        """All scenarios' axis values, shape (size, n_axes): grid in C order, or seeded samples."""
        if not self.axes:
            return np.zeros((1, 0))
        if self.mode == "random":
            rng = np.random.default_rng(self.seed)
            return np.stack([a.sample(rng, self.samples) for a in self.axes], axis=1)
        grids = [a.grid() for a in self.axes]
        mesh = np.meshgrid(*grids, indexing="ij")
        return np.stack([m.reshape(-1) for m in mesh], axis=1)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        if not self.structure:  # as before structural axes existed: old folders still resume
            d.pop("structure")
        return d


def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def axis_targets(axis_key: str, cfg: dict, table: str = "sweep") -> list[tuple[str, Any]]:
    """Resolved keys and index selectors an axis sets: ``[(key, None | int | ("node", i))]``.

    Raises ConfigError naming the axis when the key is not numeric or not in this scenario.
    """
    name = f"{table}.axes.{axis_key}"
    base = axis_key.split("[", 1)[0]
    idx = None
    if "[" in axis_key:
        if not axis_key.endswith("]"):
            raise ConfigError(f"{name}: expected key or key[index]")
        try:
            idx = int(axis_key[axis_key.index("[") + 1 : -1])
        except ValueError:
            raise ConfigError(f"{name}: the index must be an integer") from None
    if base in ALIASES:
        if base == "controller.rbf.centres" and idx is None:
            raise ConfigError(f"{name}: sweep centres by node index, e.g. {base}[0]")
        targets = []
        for k in ALIASES[base]:
            if k not in cfg:
                raise ConfigError(f"{name}: this scenario has no RBF network (controller.kind)")
            n = np.asarray(cfg[k]).shape[-1]
            if idx is not None and not (0 <= idx < n):
                raise ConfigError(f"{name}: index out of range (0..{n - 1})")
            targets.append((k, None if idx is None else ("node", idx)))
        return targets
    f = key_spec(base, cfg_kinds(cfg))
    if f is None:
        raise ConfigError(f"{name}: unknown key{suggest(base)}")
    if not f.numeric:
        raise ConfigError(
            f"{name}: {base} is structural (it changes the compiled program); "
            f"a sweep may vary only {', '.join(STRUCTURAL_AXES)} of the structural keys "
            "(one program per value); run one sweep per value of this one"
        )
    if base not in cfg or cfg[base] is None:
        if base == "controller.rbf.nodes" and "controller.rbf.centres_M" in cfg:
            return [(base, None)]
        raise ConfigError(f"{name}: {base} is not a field of this scenario's configuration")
    shape = np.shape(cfg[base])
    if idx is not None:
        n = shape[-1] if shape else 0
        if not shape or not (0 <= idx < n):
            raise ConfigError(f"{name}: index out of range for {base} of shape {shape}")
        return [(base, ("node", idx) if len(shape) == 2 else idx)]
    return [(base, None)]


def _check_axis_values(ax: Axis, vals: np.ndarray, cfg: dict, table: str = "sweep") -> None:
    name = f"{table}.axes.{ax.key}"
    if not np.all(np.isfinite(vals)):
        raise ConfigError(f"{name}: expected finite values")
    base = ax.base_key
    kinds = cfg_kinds(cfg)
    f = key_spec(base, kinds) or key_spec(base + "_M", kinds)
    if f is not None and f.lo is not None:
        ok = vals > f.lo if f.lo_open else vals >= f.lo
        if not np.all(ok):
            op = ">" if f.lo_open else ">="
            raise ConfigError(f"{name}: values out of range for {base} (expected {op} {f.lo:g})")
    if base == "controller.rbf.nodes":
        nmax = min(np.asarray(cfg[f"controller.rbf.centres_{n}"]).shape[-1] for n in RBF_NETS)
        if not np.all((vals == np.round(vals)) & (vals >= 1) & (vals <= nmax)):
            raise ConfigError(f"{name}: expected whole node counts in 1..{nmax}")
    if base == "controller.mu" and np.any(vals <= 0):
        raise ConfigError(f"{name}: values out of range for controller.mu (expected > 0)")


def _parse_axis(table: str, key: str, spec, mode: str, cfg: dict | None, problems: list[str]):
    """One axis of ``[sweep.axes]``: ``("structure", axis)`` for a structural one (its
    choices), ``("axis", axis)`` for a numeric one (checked against ``cfg`` where given), or
    None with its problem added to ``problems``."""
    name = f"{table}.axes.{key}"
    if not isinstance(spec, dict):
        problems.append(f"{name}: expected {{ values = [...] }} or {{ start, stop, num }}")
        return None
    extra = set(spec) - {"values", "start", "stop", "num", "log"}
    if extra:
        problems.append(f"{name}: unknown field(s) {sorted(extra)}")
        return None
    if key in STRUCTURAL_AXES:
        choices = SCHEMA[key].choices or ()
        v = spec.get("values")
        if set(spec) != {"values"} or not isinstance(v, list) or not v:
            problems.append(f"{name}: a structural axis takes values = [...] of {choices}")
            return None
        wrong = [x for x in v if x not in choices]
        if wrong or len(set(v)) != len(v):
            what = f"unknown {wrong}" if wrong else "repeated values"
            problems.append(f"{name}: {what}; expected distinct values of {choices}")
            return None
        return "structure", Axis(key=key, choices=tuple(v))
    if "values" in spec:
        v = spec["values"]
        if not isinstance(v, list) or not v or not all(_num(x) for x in v):
            problems.append(f"{name}: expected a non-empty list of numbers in values")
            return None
        if set(spec) - {"values"}:
            problems.append(f"{name}: give either values or start/stop/num")
            return None
        ax = Axis(key=key, values=tuple(float(x) for x in v))
    else:
        if mode == "grid" and "num" not in spec:
            problems.append(f"{name}: a grid axis needs num (how many points from start to stop)")
            return None
        s, e, n = spec.get("start"), spec.get("stop"), spec.get("num", 0)
        log = spec.get("log", False)
        if not (_num(s) and _num(e)):
            problems.append(f"{name}: expected numbers start and stop")
            return None
        if mode == "grid" and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            problems.append(f"{name}: expected an integer num >= 1 (an empty range)")
            return None
        if not isinstance(log, bool):
            problems.append(f"{name}: log must be true or false")
            return None
        if log and (s <= 0 or e <= 0):
            problems.append(f"{name}: a log range needs start > 0 and stop > 0")
            return None
        if mode == "random" and not s < e:
            problems.append(f"{name}: expected start < stop (an empty range)")
            return None
        ax = Axis(key=key, start=float(s), stop=float(e), num=int(n) if n else None, log=log)
    if cfg is None:  # the config does not resolve: still name an axis no config has
        base = key.split("[", 1)[0]
        if base not in ALIASES and key_spec(base) is None:
            problems.append(f"{name}: unknown key{suggest(base)}")
            return None
    else:
        try:
            axis_targets(key, cfg, table)
            vals = ax.grid() if (mode == "grid" or ax.values) else np.array([ax.start, ax.stop])
            _check_axis_values(ax, vals, cfg, table)
        except ConfigError as err:
            problems += err.problems
            return None
    return "axis", ax


def parse_sweep(raw: dict, cfg: dict | None = None, table: str = "sweep") -> SweepSpec:
    """Parse and check ``[sweep]``; with ``cfg`` (resolved) the axes are checked against it.

    ``table`` names the table in messages (``tune.train`` for the tuner's scenario sets).
    """
    sw = raw.get("sweep")
    if not isinstance(sw, dict):
        raise ConfigError(f"{table}: expected a [{table}] table")
    problems = []
    for k in sw:
        if k not in SWEEP_KEYS:
            problems.append(f"{table}.{k}: unknown key{suggest(k, SWEEP_KEYS, table + '.')}")
    mode = sw.get("mode", "grid")
    if mode not in ("grid", "random"):
        problems.append(f"{table}.mode: expected 'grid' or 'random', got {mode!r}")
    ints = {}
    for key, default, lo in (
        ("samples", 0, 0),
        ("seed", 0, 0),
        ("chunk_size", 1024, 1),
        ("save_trajectories", 0, 0),
    ):
        v = sw.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            problems.append(f"{table}.{key}: expected an integer >= {lo}, got {v!r}")
            v = default
        ints[key] = v
    if mode == "random" and ints["samples"] < 1:
        problems.append(f"{table}.samples: expected an integer >= 1 in random mode")
    axes_raw = sw.get("axes", {})
    if not isinstance(axes_raw, dict):
        problems.append(f"{table}.axes: expected a table of axes")
        axes_raw = {}
    axes: list[Axis] = []
    structure: list[Axis] = []
    for key, spec in axes_raw.items():
        parsed = _parse_axis(table, key, spec, mode, cfg, problems)
        if parsed is not None:
            (structure if parsed[0] == "structure" else axes).append(parsed[1])
    if problems:
        raise ConfigError(problems)
    return SweepSpec(
        axes=tuple(axes),
        mode=mode,
        samples=ints["samples"],
        seed=ints["seed"],
        chunk_size=ints["chunk_size"],
        save_trajectories=ints["save_trajectories"],
        structure=tuple(structure),
    )


def config_hash(cfg: dict, spec: SweepSpec) -> str:
    """sha256 of the resolved config and the sweep spec: a resumed sweep must match it."""
    from ..io.files import to_jsonable

    payload = json.dumps(
        {"config": {k: to_jsonable(v) for k, v in sorted(cfg.items())}, "sweep": spec.to_json()},
        sort_keys=True,
    )
    return hashlib.sha256(payload.encode()).hexdigest()


# --------------------------------------------------------------------------- to the typed tree
def sweep_axes(cfg: dict, spec: SweepSpec, table: str = "sweep"):
    """Each numeric axis of ``spec`` as the accessors it sets on the parameter tree of ``cfg``
    (an alias sets several: a width shared by the three networks)."""
    out = []
    for ax in spec.axes:
        accs = []
        for key, sel in axis_targets(ax.key, cfg, table):
            index = sel[1] if isinstance(sel, tuple) else sel  # ("node", i): the last axis
            accs.append(accessor(key, index))
        out.append(tuple(accs))
    return tuple(out)


def sweep_base(cfg: dict, spec: SweepSpec, params: ScenarioParams | None = None) -> ScenarioParams:
    """The parameter tree every scenario of the sweep starts from: ``params`` (a tree of the
    config's structure with other values: tuned gains) or the config's own, with the node count
    made a value (all nodes on) when an axis sets it and the config does not."""
    params = params_from_config(cfg) if params is None else params
    sets_nodes = any(ax.base_key == "controller.rbf.nodes" for ax in spec.axes)
    if sets_nodes and params.controller.rbf.nodes is None:
        r = params.controller.rbf
        nmax = max(np.shape(getattr(r, f"centres_{n}"))[-1] for n in RBF_NETS)
        params = eqx.tree_at(
            lambda t: t.controller.rbf.nodes, params, np.asarray(float(nmax)),
            is_leaf=lambda x: x is None,
        )  # fmt: skip
    return params


def check_p_axes(cfg, spec: SweepSpec, values: np.ndarray, table: str = "sweep"):
    """Every scenario's lumped ``plant.p`` (the config's with the ``plant.p`` axes' values)
    meets :data:`LUMPED_P_RULE`; ConfigError naming the axes otherwise."""
    ps = [i for i, a in enumerate(spec.axes) if a.base_key == "plant.p"]
    if not ps:
        return
    p = np.broadcast_to(np.asarray(cfg["plant.p"], float), (values.shape[0], 5)).copy()
    for i in ps:
        ax = spec.axes[i]
        if ax.index is None:
            p[:] = values[:, i : i + 1]
        else:
            p[:, ax.index] = values[:, i]
    if not np.all(lumped_p_ok(p)):
        names = ", ".join(f"{table}.axes.{spec.axes[i].key}" for i in ps)
        raise ConfigError(f"{names}: values break {LUMPED_P_RULE}")


def check_sweep(raw: dict, table: str = "sweep") -> tuple[dict, SweepSpec]:
    """Every check ``ara-jax sweep`` makes of a raw config before it computes anything (and
    ``ara-jax validate`` of a file with a ``[sweep]``): the config resolves, the axes exist in
    the scenario of every structural combination, their values are in range there and keep the
    lumped ``plant.p`` physical. Returns ``(resolved config, spec)``; raises one ConfigError
    listing every problem found (a config that does not resolve: its problems and those the
    sweep table has on its own)."""
    collect = Problems()
    cfg = collect(resolve, raw)
    spec = collect(parse_sweep, raw, cfg, table)
    if cfg is not None and spec is not None:
        numeric = spec.numeric()
        values = numeric.values()
        for combo in spec.combinations():
            r = raw
            for ax, v in zip(spec.structure, combo):
                r = apply_override(r, ax.key, v)
            cfg_k = collect(resolve, r) if combo else cfg
            if cfg_k is None:
                continue
            if combo:
                collect(parse_sweep, r, cfg_k, table)
            collect(check_p_axes, cfg_k, numeric, values, table)
    collect.raise_any()
    return cfg, spec
