"""Batched sweeps: chunks of scenarios, vmapped and sharded over every device, resumable.

The scenario parameters are traced inputs of one compiled program, so the whole sweep compiles once
whatever the number of chunks (the last chunk is padded). Each chunk is split over
``jax.devices()`` (all processes' devices in a multi-process run); every device maps its share in
fixed-width groups, each ``vmap`` of the single-trajectory simulation. Only metrics leave the
device, so memory is bounded by ``chunk_size``; each finished chunk is written atomically and
skipped when the same command runs again.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ConfigError
from ..config.build import build_scenario, split_config
from ..config.load import config_dtype, config_jsonable
from ..config.schema import key_unit, sim_settings
from ..io.files import atomic_write_bytes, mark_out_dir, write_csv, write_json
from ..sim.simulate import METRIC_NAMES, METRIC_UNITS, simulate_trajectory
from .spec import SweepSpec, axis_targets, config_hash

__all__ = [
    "SweepResult",
    "run_sweep",
    "run_structured_sweep",
    "make_chunk_runner",
    "chunk_numeric",
    "shared_numeric",
    "swept_keys",
    "base_numeric",
    "cpu_threads",
]

STATUS = ("ok", "diverged", "non-finite")


class SweepResult(NamedTuple):
    values: np.ndarray  # (n, n_axes)
    metrics: dict[str, np.ndarray]  # name -> (n, 2); diverged, nonfinite, t_diverged -> (n,)
    status: list[str]
    wall_s: float
    scenarios_per_s: float
    trajectories: dict[str, np.ndarray] | None
    out_dir: Path | None
    chunks_computed: int = 0  # by this call
    chunks_skipped: int = 0  # found on disk, finished by an earlier run
    labels: dict[str, list[str]] | None = None  # structural axis -> its value in each row
    parts: list | None = None  # a structural sweep's result for each combination
    scenarios_computed: int = 0  # by this call (scenarios_per_s is theirs)


def swept_keys(base: dict[str, np.ndarray], targets) -> tuple[str, ...]:
    """The numeric keys some axis sets (sorted): the batched inputs of the sweep program. With
    no axis, the first base key, so that the program still has a batch to map."""
    keys = sorted({k for tlist in targets for k, _ in tlist})
    return tuple(keys) if keys else tuple(sorted(base))[:1]


def shared_numeric(base: dict[str, np.ndarray], targets) -> dict[str, np.ndarray]:
    """The numeric values no axis sets: one copy for the whole sweep, not one per scenario."""
    swept = set(swept_keys(base, targets))
    return {k: np.asarray(v, np.float64) for k, v in base.items() if k not in swept}


def chunk_numeric(
    base: dict[str, np.ndarray], targets, values: np.ndarray, keys=None
) -> dict[str, np.ndarray]:
    """Numeric config of a batch: the base values broadcast to (B, ...) with the axes applied;
    only ``keys`` of it when given (:func:`swept_keys` for the sweep program)."""
    B = values.shape[0]
    out = {
        k: np.broadcast_to(np.asarray(v, np.float64), (B, *np.shape(v))).copy()
        for k, v in base.items()
        if keys is None or k in keys
    }
    for a, tlist in enumerate(targets):
        col = values[:, a]
        for key, sel in tlist:
            if key not in out:  # controller.rbf.nodes not configured: all nodes on by default
                out[key] = np.full((B,), np.nan)
            arr = out[key]
            if sel is None:
                arr[...] = col.reshape((B,) + (1,) * (arr.ndim - 1))
            elif isinstance(sel, tuple):  # ("node", i): the last axis
                arr[..., sel[1]] = (
                    col.reshape((B,) + (1,) * (arr.ndim - 2)) if arr.ndim > 2 else col
                )
            else:
                arr[:, sel] = col
    return out


def base_numeric(cfg: dict, targets) -> tuple[dict, dict]:
    """A resolved config split into its static part (structure, strings) and its numeric base
    values (float64 arrays), with ``controller.rbf.nodes`` made numeric when an axis sets it."""
    static, numeric = split_config(cfg)
    numeric = {k: np.asarray(v, np.float64) for k, v in numeric.items()}
    needs_nodes = any(k == "controller.rbf.nodes" for t in targets for k, _ in t)
    if needs_nodes and "controller.rbf.nodes" not in numeric:
        nmax = max(np.asarray(cfg[f"controller.rbf.centres_{n}"]).shape[-1] for n in "MCG")
        numeric["controller.rbf.nodes"] = np.asarray(float(nmax))
        static.pop("controller.rbf.nodes", None)
    return static, numeric


#: Scenarios per group of the sweep kernel, in every precision. XLA's CPU runtime runs a loop
#: body's kernels one after another (no scheduling overhead) while every buffer is at most 512
#: bytes, so groups were 512 bytes wide (64 lanes in float64); with the command's small-loop
#: option (cli/_xla.py) each group's loop is one function whatever its width, and 64 float64
#: lanes with 512-bit vectors made LLVM take over 20 GB to compile it (128 or 32: 0.4 GB).
GROUP_LANES = 128


class _Static:
    """A sweep's structural config as a hashable static argument: programs of equal structure
    (and settings and dtype) are one entry of ``jax.jit``'s cache, traced and compiled once per
    process, however many sweeps, evaluations or tests ask for them."""

    def __init__(self, static: dict):
        self.config = dict(static)
        self._key = tuple(sorted((k, _freeze(v)) for k, v in static.items()))

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, _Static) and self._key == other._key


def _freeze(v):
    if isinstance(v, dict):
        return tuple(sorted((k, _freeze(x)) for k, x in v.items()))
    if isinstance(v, (list, tuple)):
        return tuple(_freeze(x) for x in v)
    if isinstance(v, np.ndarray):
        return (v.dtype.str, v.shape, tuple(v.ravel().tolist()))
    return (type(v).__name__, v)


def _grouped(numeric, shared, static: _Static, settings, dtype_name: str):
    dtype = np.dtype(dtype_name)
    g = GROUP_LANES

    def one(numeric, shared):
        scenario = build_scenario({**static.config, **shared, **numeric}, dtype)
        return simulate_trajectory(scenario, settings, False).metrics

    # The values no axis sets enter unbatched: what depends on them alone (the reference's
    # sines at a time step, products of gains) is computed once per group, not once per lane.
    group = jax.vmap(one, in_axes=(0, None))
    n = jax.tree_util.tree_leaves(numeric)[0].shape[0]
    pad = -n % g  # padded with copies of its last scenario: the kernel sees whole groups

    def shape(x):
        if pad:
            x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], axis=0)
        return x.reshape(-1, g, *x.shape[1:])

    out = jax.lax.map(lambda b: group(b, shared), jax.tree_util.tree_map(shape, numeric))
    return jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:])[:n], out)


#: The sweep's one program: JAX's jit cache, keyed by the static structure, settings and dtype
#: (``_CHUNK_PROGRAM._cache_size()`` counts its traces; tests check a sweep traces once).
_CHUNK_PROGRAM = jax.jit(_grouped, static_argnums=(2, 3, 4))


def make_chunk_runner(static: dict, settings, dtype):
    """A jitted ``(numeric batch, shared) -> metrics batch`` for this sweep's structure.

    ``numeric``: arrays of shape (B, ...) (the swept values); ``shared``: the values every
    scenario has in common, unbatched (default none: then every value is in ``numeric``).

    The batch (each device's share of it) is padded to whole groups of a fixed width and mapped
    group by group, each group ``vmap`` of the one-trajectory simulation. Every scenario is so
    computed by the same kernel, in a lane of the same vector code, whatever the chunk size, the
    number of devices or processes: results do not depend on how a sweep is split (bit for bit,
    on one machine, jaxlib and flags). One program for one device: :func:`run_sweep` calls it
    on every device's share of a chunk (the same executable code on each). Runners of equal
    ``static``, ``settings`` and ``dtype`` share one compiled program.
    """
    key, name = _Static(static), np.dtype(dtype).name

    def runner(numeric, shared=None):
        return _CHUNK_PROGRAM(numeric, shared or {}, key, settings, name)

    runner.lower = lambda numeric, shared=None: _CHUNK_PROGRAM.lower(
        numeric, shared or {}, key, settings, name
    )
    return runner


class Progress:
    """One line on stderr: chunks done, scenarios per second, time left."""

    def __init__(self, n_chunks: int, n_scenarios: int, stream=None, enabled=True):
        self.n_chunks, self.n = n_chunks, n_scenarios
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.done_scen = 0
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def note(self, msg: str) -> None:
        """A line of its own (before the bar starts, or between runs of it)."""
        if self.enabled:
            print(msg, file=self.stream, flush=True)

    def update(self, chunks_done: int, scen_done_now: int, skipped: int = 0):
        if not self.enabled:
            return
        self.done_scen += scen_done_now
        el = time.perf_counter() - self.t0
        rate = self.done_scen / el if el > 0 else 0.0
        left_scen = max(self.n - skipped - self.done_scen, 0)
        eta = left_scen / rate if rate > 0 else float("nan")
        width = 24
        fill = int(width * chunks_done / max(self.n_chunks, 1))
        bar = "#" * fill + "-" * (width - fill)
        eta_s = "?" if not math.isfinite(eta) else time.strftime("%H:%M:%S", time.gmtime(eta))
        msg = f"[{bar}] {chunks_done}/{self.n_chunks} chunks  {rate:,.0f} scenarios/s  left {eta_s}"
        if self.tty:
            print("\r" + msg, end="", file=self.stream, flush=True)
            if chunks_done == self.n_chunks:
                print(file=self.stream)
        else:
            print(msg, file=self.stream, flush=True)


def _lanes(numeric: dict, start: int, share: int, first: int, width: int) -> dict:
    """Rows ``start : start + share`` of a chunk placed at lanes ``first mod g ...`` of a batch of
    ``width`` (a multiple of the group width g), the other lanes copies of the first row."""
    out = {}
    for k, v in numeric.items():
        rows = v[start : start + share]
        off = first % GROUP_LANES
        full = np.broadcast_to(rows[:1], (width, *rows.shape[1:])).copy()
        full[off : off + share] = rows
        out[k] = full
    return out


def cpu_threads() -> int:
    """The CPUs this process may run on (its affinity mask; all of the machine's otherwise)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _workers(threads: int | None, n_local: int, share: int, g: int) -> int:
    """Host threads per device: by default one per CPU this process may use, divided among its
    CPU devices (1 on other backends), never more than the share has groups (a small sweep is
    not padded to more groups than it fills)."""
    if threads is None:
        cpu = jax.default_backend() == "cpu"
        threads = max(1, cpu_threads() // max(n_local, 1)) if cpu else 1
    return max(1, min(int(threads), -(-share // g)))


def _status(diverged, nonfinite) -> list[str]:
    return [
        "non-finite" if nf else ("diverged" if d else "ok") for d, nf in zip(diverged, nonfinite)
    ]


def _check_p_axes(cfg, spec: SweepSpec, values: np.ndarray):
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
    ok = (p[:, 0] > 0) & (p[:, 1] > 0) & (p[:, 0] * p[:, 1] > p[:, 2] ** 2)
    if not np.all(ok):
        names = ", ".join(f"sweep.axes.{spec.axes[i].key}" for i in ps)
        raise ConfigError(f"{names}: values make M not positive definite (need p1*p2 > p3^2)")


def run_sweep(
    cfg: dict,
    spec: SweepSpec,
    out_dir: str | Path | None = None,
    progress: bool = True,
    mesh_devices=None,
    on_chunk=None,
    threads: int | None = None,
) -> SweepResult:
    """Run a sweep; with ``out_dir`` it is resumable and writes results.csv and manifest.json.

    ``on_chunk(index, computed)``, if given, is called after each chunk computed by this call
    (and written, with ``out_dir``): ``index`` of the chunk, ``computed`` so far. An exception
    it raises stops the sweep there; a later call with the same ``out_dir`` resumes.

    ``threads``: host threads per device, each running the chunk program on its piece of the
    device's share at once (XLA runs one group program on one core); default one per CPU this
    process may use. The results do not depend on it, bit for bit (each scenario keeps its
    lane)."""
    from .._version import __version__

    t_start = time.perf_counter()
    dtype = config_dtype(cfg)
    settings = sim_settings(cfg)
    targets = [axis_targets(a.key, cfg) for a in spec.axes]
    values = spec.values()
    _check_p_axes(cfg, spec, values)
    n = values.shape[0]
    static, base = base_numeric(cfg, targets)

    devices = mesh_devices if mesh_devices is not None else jax.devices()
    n_dev = len(devices)
    chunk = int(math.ceil(min(spec.chunk_size, max(n, 1)) / n_dev) * n_dev)
    n_chunks = int(math.ceil(n / chunk))
    runner = make_chunk_runner(static, settings, dtype)
    swept = swept_keys(base, targets)
    shared = {k: v.astype(np.dtype(dtype)) for k, v in shared_numeric(base, targets).items()}
    multi = jax.process_count() > 1
    # Each device runs the same one-device program on its share of every chunk (not one SPMD
    # program partitioned over devices, whose code XLA specialises to the partition).
    share = chunk // n_dev
    # Scenario i always runs in lane i mod g of a group (on the floating base the lane's position
    # changed a float32 result by one rounding): a share starting off a group boundary is shifted
    # into place, which needs one group more unless every share starts on a boundary.
    g_w = GROUP_LANES
    aligned = chunk % g_w == 0 and share % g_w == 0
    mine = [(i, d) for i, d in enumerate(devices) if d.process_index == jax.process_index()]
    writer = jax.process_index() == 0
    # Each local device's share is cut into pieces of `sub` scenarios (whole groups when the
    # share is aligned), one host thread each; every piece is placed as a share would be.
    n_work = _workers(threads, len(mine), share, g_w)
    sub = -(-share // n_work)
    if aligned:
        sub = -(-sub // g_w) * g_w
    n_work = -(-share // sub)
    width_sub = sub if aligned else (-(-(sub + g_w - 1) // g_w)) * g_w
    pieces = [
        (i * share + j * sub, min(sub, share - j * sub), d) for i, d in mine for j in range(n_work)
    ]
    pool = None
    if n_work > 1:
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(len(pieces), thread_name_prefix="ara-jax-sweep")

    chunk_dir = None
    done = np.zeros(n_chunks, bool)
    h = config_hash(cfg, spec)
    if out_dir is not None:
        out_dir = mark_out_dir(out_dir) if writer else Path(out_dir)
        chunk_dir = out_dir / "chunks"
        state_path = out_dir / "sweep_state.json"
        state = {"config_sha256": h, "scenarios": n, "chunk": chunk, "chunks": n_chunks}
        if state_path.exists():
            import json

            old = json.loads(state_path.read_text())
            if old.get("config_sha256") != h:
                raise ConfigError(
                    f"sweep: {out_dir} holds a sweep of a different config "
                    "(the config or sweep spec changed); use another --out or delete that folder"
                )
            if old.get("chunk") != chunk:
                raise ConfigError(
                    f"sweep: {out_dir} was run with {old.get('chunk')} scenarios per chunk "
                    f"and this run uses {chunk} (another device count?); use another --out"
                )
        elif writer:
            write_json(state_path, state)
        for c in range(n_chunks):
            done[c] = (chunk_dir / f"chunk_{c:05d}.npz").exists()
        if multi:
            from jax.experimental import multihost_utils

            done = np.asarray(multihost_utils.broadcast_one_to_all(done))

    results: dict[int, dict[str, np.ndarray]] = {}
    bar = Progress(n_chunks, n, enabled=progress and writer)
    skipped = int(done.sum())
    if skipped == n_chunks:
        bar.note(f"already finished: all {n_chunks} chunks are on disk in {chunk_dir}/")
    elif skipped:
        bar.note(
            f"resuming: {skipped} of {n_chunks} chunks already on disk, "
            f"computing the other {n_chunks - skipped}"
        )
    if skipped < n_chunks:
        bar.note(
            f"compiling the sweep program ({chunk} scenarios a chunk, {settings.n_steps} steps); "
            "the first chunk includes it ..."
        )
    on_device = {d: jax.device_put(shared, d) for _, d in mine}
    computed = 0
    n_computed = 0
    t_compute = time.perf_counter()
    try:
        for c in range(n_chunks):
            lo, hi = c * chunk, min(n, (c + 1) * chunk)
            if done[c]:
                continue
            idx = np.arange(lo, lo + chunk)
            idx = np.minimum(idx, n - 1)  # pad the last chunk by repeating its last scenario
            numeric = chunk_numeric(base, targets, values[idx], swept)
            numeric = {k: v.astype(np.dtype(dtype)) for k, v in numeric.items()}

            def piece(start, size, d):
                lanes = _lanes(numeric, start, size, lo + start, width_sub)
                return runner(jax.device_put(lanes, d), on_device[d])

            if pool is None:  # dispatched asynchronously: the devices run at once
                outs = [piece(*pc) for pc in pieces]
            else:  # one host thread a piece: XLA runs each piece's program on its own core
                futures = [
                    pool.submit(lambda pc: jax.block_until_ready(piece(*pc)), pc) for pc in pieces
                ]
                outs = [f.result() for f in futures]
            m = jax.tree_util.tree_map(
                lambda *x: np.concatenate(
                    [
                        np.asarray(a)[(lo + st) % g_w : (lo + st) % g_w + size]
                        for a, (st, size, _) in zip(x, pieces)
                    ]  # fmt: skip
                ),
                *outs,
            )
            if multi:
                from jax.experimental import multihost_utils

                m = multihost_utils.process_allgather(m, tiled=True)
            m = jax.tree_util.tree_map(lambda x: np.asarray(x)[: hi - lo], m)
            arrays = {name: np.asarray(getattr(m, name)) for name in m._fields}
            results[c] = arrays
            computed += 1
            n_computed += hi - lo
            if chunk_dir is not None and writer:
                import io

                buf = io.BytesIO()
                np.savez(buf, **arrays)
                atomic_write_bytes(chunk_dir / f"chunk_{c:05d}.npz", buf.getvalue())
            bar.update(skipped + computed, hi - lo, skipped=skipped * chunk)
            if on_chunk is not None:
                on_chunk(c, computed)
    finally:
        if pool is not None:
            pool.shutdown()

    # Gather every chunk (the computed ones and those a previous run finished).
    parts = []
    for c in range(n_chunks):
        if c in results:
            parts.append(results[c])
        else:
            with np.load(chunk_dir / f"chunk_{c:05d}.npz") as z:
                parts.append({k: z[k] for k in z.files})
    metrics = {k: np.concatenate([p[k] for p in parts], axis=0) for k in parts[0]}
    status = _status(metrics["diverged"], metrics["nonfinite"])
    wall = time.perf_counter() - t_start
    elapsed = time.perf_counter() - t_compute
    rate = n_computed / elapsed if n_computed and elapsed > 0 else 0.0

    traj = None
    k = min(spec.save_trajectories, n)
    if k > 0 and writer:
        single = jax.jit(
            jax.vmap(
                lambda num: (
                    simulate_trajectory(
                        build_scenario({**static, **num}, dtype), settings, True
                    ).trajectory
                )
            )
        )
        num = chunk_numeric(base, targets, values[:k])
        num = {kk: jnp.asarray(v, dtype) for kk, v in num.items()}
        traj = {f: np.asarray(x) for f, x in single(num)._asdict().items()}

    res = SweepResult(
        values, metrics, status, wall, rate, traj, out_dir, computed, skipped,
        scenarios_computed=n_computed,
    )  # fmt: skip
    finished_before = computed == 0 and out_dir is not None and (out_dir / "manifest.json").exists()
    if out_dir is not None and writer and not finished_before:
        # A re-run of a finished sweep leaves results.csv and manifest.json (its timing) alone.
        write_results(out_dir, cfg, spec, res, devices, __version__, h)
    return res


def results_table(spec: SweepSpec, res: SweepResult) -> tuple[list[str], list[list[Any]]]:
    labels = res.labels or {}
    header = ["index"] + [a.key for a in spec.structure] + [a.key for a in spec.axes]
    for name in METRIC_NAMES:
        header += [f"{name}_1", f"{name}_2"]
    header += ["t_diverged", "status"]
    rows = []
    m = res.metrics
    for i in range(res.values.shape[0]):
        row: list[Any] = [i, *(labels[a.key][i] for a in spec.structure), *res.values[i].tolist()]
        for name in METRIC_NAMES:
            row += [float(m[name][i, 0]), float(m[name][i, 1])]
        row += [float(m["t_diverged"][i]), res.status[i]]
        rows.append(row)
    return header, rows


def results_units(spec: SweepSpec) -> dict[str, str]:
    """The unit of every results.csv column ("" for a count, a status or a unitless key)."""
    units = {"index": ""}
    units.update({a.key: "" for a in spec.structure})
    units.update({a.key: key_unit(a.key) for a in spec.axes})
    for name in METRIC_NAMES:
        units[f"{name}_1"] = units[f"{name}_2"] = METRIC_UNITS[name]
    units.update(t_diverged="s", status="")
    return units


def write_results(out_dir: Path, cfg, spec: SweepSpec, res: SweepResult, devices, version, h):
    header, rows = results_table(spec, res)
    write_csv(out_dir / "results.csv", header, rows)
    counts = {s: res.status.count(s) for s in STATUS}
    write_json(
        out_dir / "manifest.json",
        {
            "config": config_jsonable(cfg),
            "sweep": spec.to_json(),
            "config_sha256": h,
            "scenarios": int(res.values.shape[0]),
            "precision": cfg["sim.precision"],
            "group_width": GROUP_LANES,
            "status_counts": counts,
            "units": results_units(spec),
            "versions": {"ara_jax": version, "jax": jax.__version__, "numpy": np.__version__},
            "devices": [str(d) for d in devices],
            "processes": jax.process_count(),
            # Results are the same bit for bit under the same jaxlib and XLA flags.
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "chunks": {"computed": res.chunks_computed, "skipped": res.chunks_skipped},
            # Timing of the work this run did (a resumed run: its chunks only, not the skipped).
            "wall_s": res.wall_s,
            "scenarios_per_s": res.scenarios_per_s,
            "trajectory_steps_per_s": res.scenarios_per_s * sim_settings(cfg).n_steps,
        },
    )
    if res.trajectories is not None:
        import io

        buf = io.BytesIO()
        np.savez(buf, values=res.values[: res.trajectories["t"].shape[0]], **res.trajectories)
        atomic_write_bytes(out_dir / "trajectories.npz", buf.getvalue())


def run_structured_sweep(
    raw: dict,
    spec: SweepSpec,
    out_dir: str | Path | None = None,
    progress: bool = True,
    mesh_devices=None,
    on_chunk=None,
    threads: int | None = None,
) -> SweepResult:
    """A sweep whose axes may be structural (``spec.structure``: the controller's kind, a sign,
    the solver): each combination of their values is resolved from ``raw`` and run as its own
    sweep of the numeric axes (its own compiled program, resumable in ``out_dir/parts/NN``),
    and the rows come together in one results.csv, a column per structural key, the
    combinations outermost in the order given. Without structural axes, :func:`run_sweep`."""
    from ..config.schema import apply_override, resolve

    if not spec.structure:
        return run_sweep(resolve(raw), spec, out_dir, progress, mesh_devices, on_chunk, threads)
    from .._version import __version__

    out_dir = Path(out_dir) if out_dir is not None else None
    writer = jax.process_index() == 0
    if out_dir is not None and writer:
        mark_out_dir(out_dir)
    numeric = spec.numeric()
    combos = spec.combinations()
    parts: list[SweepResult] = []
    for k, combo in enumerate(combos):
        r = raw
        for ax, v in zip(spec.structure, combo):
            r = apply_override(r, ax.key, v)
        cfg_k = resolve(r)
        if progress and writer:
            said = ", ".join(f"{a.key} = {v}" for a, v in zip(spec.structure, combo))
            print(f"[{k + 1}/{len(combos)}] {said}", file=sys.stderr, flush=True)
        sub = out_dir / "parts" / f"{k:02d}" if out_dir is not None else None
        parts.append(run_sweep(cfg_k, numeric, sub, progress, mesh_devices, on_chunk, threads))
    n = numeric.numeric_size
    labels = {a.key: [c[i] for c in combos for _ in range(n)] for i, a in enumerate(spec.structure)}
    metrics = {k: np.concatenate([p.metrics[k] for p in parts]) for k in parts[0].metrics}
    n_done = [p.scenarios_computed for p in parts]
    busy = sum(d / p.scenarios_per_s for d, p in zip(n_done, parts) if d and p.scenarios_per_s)
    res = SweepResult(
        values=np.concatenate([p.values for p in parts]),
        metrics=metrics,
        status=[s for p in parts for s in p.status],
        wall_s=sum(p.wall_s for p in parts),
        scenarios_per_s=sum(n_done) / busy if busy > 0 else 0.0,
        trajectories=None,
        out_dir=out_dir,
        chunks_computed=sum(p.chunks_computed for p in parts),
        chunks_skipped=sum(p.chunks_skipped for p in parts),
        labels=labels,
        parts=parts,
        scenarios_computed=sum(n_done),
    )
    finished_before = (
        res.chunks_computed == 0 and out_dir is not None and (out_dir / "manifest.json").exists()
    )
    if out_dir is not None and writer and not finished_before:
        cfg = resolve(raw)
        devices = mesh_devices if mesh_devices is not None else jax.devices()
        write_results(out_dir, cfg, spec, res, devices, __version__, config_hash(cfg, spec))
    return res
