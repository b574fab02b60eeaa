"""Batched sweeps: chunks of scenarios, vmapped and sharded over every device, resumable.

A sweep is a base :class:`~ara_jax.sim.params.ScenarioParams`, its axes (a tuple of
:class:`~ara_jax.sim.params.Accessor` per axis) and a ``(n, n_axes)`` array of values: scenario
``i`` is the base with axis ``a`` set to ``values[i, a]``. The values and the base are traced
inputs of one compiled program, so the whole sweep compiles once whatever the number of chunks
(the last chunk is padded). Each chunk is split over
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
from ..io.files import read_npz, write_json, write_npz
from ..sim.loops import PrescribedLoop, loop_of
from ..sim.params import ScenarioParams, apply_axes, cast
from ..sim.simulate import SimSettings

__all__ = [
    "on_threads",
    "SweepResult",
    "run_batch",
    "make_chunk_runner",
    "cpu_threads",
    "GROUP_LANES",
    "STATUS",
    "ChunkStore",
    "rate_text",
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
    #: The metrics of the loop that ran the scenarios, in results.csv's order
    #: (:attr:`~ara_jax.sim.loops.AbstractLoop.metric_names`).
    metric_names: tuple[str, ...] = ()


#: Scenarios per group of the prescribed base's sweep kernel (the loop's
#: :attr:`~ara_jax.sim.loops.AbstractLoop.group_lanes`; each loop declares its own). XLA's CPU
#: runtime runs a loop body's kernels one after another (no scheduling overhead) while every
#: buffer is at most 512 bytes, so groups were 512 bytes wide (64 lanes in float64); with the
#: command's small-loop option (app/_xla.py) each group's loop is one function whatever its
#: width.
GROUP_LANES = PrescribedLoop.group_lanes


def _grouped(values, base: ScenarioParams, axes, settings: SimSettings, dtype_name: str):
    dtype = np.dtype(dtype_name)
    g = loop_of(base).group_lanes

    def one(row, base):
        params = apply_axes(base, axes, row)
        return loop_of(params).outcome(params, settings, dtype)

    # The base enters unbatched: what depends on values no axis sets (the reference's sines at a
    # time step, products of gains) is computed once per group, not once per lane.
    group = jax.vmap(one, in_axes=(0, None))
    n = values.shape[0]
    pad = -n % g  # padded with copies of its last scenario: the kernel sees whole groups
    if pad:
        values = jnp.concatenate([values, jnp.repeat(values[-1:], pad, axis=0)], axis=0)
    out = jax.lax.map(lambda b: group(b, base), values.reshape(-1, g, values.shape[1]))
    return jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:])[:n], out)


#: The sweep's one program: JAX's jit cache, keyed by the base tree's structure (its static
#: fields and shapes), the axes' accessors, the settings and the dtype
#: (``_CHUNK_PROGRAM._cache_size()`` counts its traces; tests check a sweep traces once).
_CHUNK_PROGRAM = jax.jit(_grouped, static_argnums=(2, 3, 4))


def make_chunk_runner(axes, settings: SimSettings, dtype):
    """A jitted ``(values, base) -> metrics batch`` for sweeps along ``axes``.

    ``values``: (B, n_axes) in ``dtype``, a scenario a row; ``base``: the
    :class:`~ara_jax.sim.params.ScenarioParams` every scenario starts from (unbatched, its leaves
    in ``dtype``); ``axes``: a tuple of accessors per column of ``values``.

    The batch (each device's share of it) is padded to whole groups of a fixed width and mapped
    group by group, each group ``vmap`` of the one-trajectory simulation. Every scenario is so
    computed by the same kernel, in a lane of the same vector code, whatever the chunk size, the
    number of devices or processes: results do not depend on how a sweep is split (bit for bit,
    on one machine, jaxlib and flags). One program for one device: :func:`run_batch` calls it
    on every device's share of a chunk (the same executable code on each). Runners of equal
    axes, settings and dtype share one compiled program for bases of one structure.
    """
    axes, name = tuple(tuple(a) for a in axes), np.dtype(dtype).name

    def runner(values, base):
        return _CHUNK_PROGRAM(values, base, axes, settings, name)

    runner.lower = lambda values, base: _CHUNK_PROGRAM.lower(values, base, axes, settings, name)
    return runner


def rate_text(rate: float) -> str:
    """A rate as a progress line shows it: whole numbers from 10 up, two digits below (a free
    base's sweep may run a few scenarios a second)."""
    return f"{rate:,.0f}" if rate >= 10 else f"{rate:.2g}"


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
        msg = f"[{bar}] {chunks_done}/{self.n_chunks} chunks  {rate_text(rate)} scenarios/s"
        msg += f"  left {eta_s}"
        if self.tty:
            print("\r" + msg, end="", file=self.stream, flush=True)
            if chunks_done == self.n_chunks:
                print(file=self.stream)
        else:
            print(msg, file=self.stream, flush=True)


def _lanes(
    values: np.ndarray, start: int, share: int, first: int, width: int, g: int
) -> np.ndarray:
    """Rows ``start : start + share`` of a chunk placed at lanes ``first mod g ...`` of a batch of
    ``width`` (a multiple of the group width g), the other lanes copies of the first row."""
    rows = values[start : start + share]
    off = first % g
    full = np.broadcast_to(rows[:1], (width, *rows.shape[1:])).copy()
    full[off : off + share] = rows
    return full


def cpu_threads() -> int:
    """The CPUs this process may run on (its affinity mask; all of the machine's otherwise)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def on_threads(fns: list, threads: int | None = None, name: str = "ara-jax") -> list:
    """``[f() for f in fns]``, on up to ``threads`` host threads at once (default one per CPU
    this process may use, :func:`cpu_threads`), in order. XLA's CPU runtime runs one program
    call on one core and lets go of Python's lock meanwhile: calls on threads fill the cores."""
    n = min(len(fns), threads or cpu_threads())
    if n <= 1:
        return [f() for f in fns]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(n, thread_name_prefix=name) as pool:
        return [f.result() for f in [pool.submit(f) for f in fns]]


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


class _Plan(NamedTuple):
    """How a sweep of ``n`` scenarios is cut: ``chunk`` scenarios a chunk (a multiple of the
    device count), ``n_chunks``; each device's share of a chunk cut into ``pieces``
    ``(start in the chunk, size, device)`` of this process's devices, one host thread each
    (``threads`` a device), every piece run as a batch of ``width`` lanes (whole groups)."""

    chunk: int
    n_chunks: int
    pieces: list
    width: int
    threads: int
    local_devices: list


def _plan(n: int, chunk_size: int, mesh_devices, threads: int | None, g_w: int) -> _Plan:
    """The cut of ``n`` scenarios for the sweep's kernel in groups of ``g_w`` lanes (the loop's
    ``group_lanes``)."""
    devices = mesh_devices if mesh_devices is not None else jax.devices()
    n_dev = len(devices)
    chunk = int(math.ceil(min(chunk_size, max(n, 1)) / n_dev) * n_dev)
    n_chunks = int(math.ceil(n / chunk))
    # Each device runs the same one-device program on its share of every chunk (not one SPMD
    # program partitioned over devices, whose code XLA specialises to the partition).
    share = chunk // n_dev
    # Scenario i always runs in lane i mod g of a group (on the floating base the lane's position
    # changed a float32 result by one rounding): a share starting off a group boundary is shifted
    # into place, which needs one group more unless every share starts on a boundary.
    aligned = chunk % g_w == 0 and share % g_w == 0
    mine = [(i, d) for i, d in enumerate(devices) if d.process_index == jax.process_index()]
    # Each local device's share is cut into pieces of `sub` scenarios (whole groups when the
    # share is aligned), one host thread each; every piece is placed as a share would be.
    n_work = _workers(threads, len(mine), share, g_w)
    sub = -(-share // n_work)
    if aligned:
        sub = -(-sub // g_w) * g_w
    n_work = -(-share // sub)
    pieces = [
        (i * share + j * sub, min(sub, share - j * sub), d) for i, d in mine for j in range(n_work)
    ]
    width = sub if aligned else _width(n_chunks, chunk, share, sub, n_work, n_dev, g_w)
    return _Plan(chunk, n_chunks, pieces, width, n_work, mine)


def _width(n_chunks: int, chunk: int, share: int, sub: int, n_work: int, n_dev: int, g: int):
    """The lanes, in whole groups of ``g``, that the widest piece needs where pieces start off a
    group boundary: its first scenario's lane (the scenario's index mod ``g``) plus its size,
    over every chunk's pieces on every device (one program for all). A sweep of 63 scenarios
    in groups of 128 runs as one group of 128, not two (the bound ``sub + g - 1`` for any
    start gave 256: twice the work for the small sweeps of the demo, the tuner's evaluations
    and the envelope)."""
    starts = range(0, n_dev * share, share)
    need = max(
        (c * chunk + i + j * sub) % g + min(sub, share - j * sub)
        for c in range(min(n_chunks, g))  # (c * chunk) mod g repeats within g chunks
        for i in starts
        for j in range(n_work)
    )
    return -(-need // g) * g


class ChunkStore:
    """A sweep's chunks on disk, for resuming: ``out_dir/chunks/chunk_NNNNN.npz`` (each written
    atomically when computed) and ``out_dir/sweep_state.json``, which guards the sweep's
    ``fingerprint`` (a hash of whatever defines its scenarios) and its chunk size."""

    def __init__(self, out_dir: str | Path, fingerprint: str):
        self.out_dir, self.fingerprint = Path(out_dir), fingerprint
        self.chunk_dir = self.out_dir / "chunks"

    def path(self, c: int) -> Path:
        return self.chunk_dir / f"chunk_{c:05d}.npz"

    def open(self, n: int, chunk: int, n_chunks: int, writer: bool) -> np.ndarray:
        """Check (or, first time, write) the state; which chunks are on disk, (n_chunks,)."""
        state_path = self.out_dir / "sweep_state.json"
        state = {"config_sha256": self.fingerprint, "scenarios": n, "chunk": chunk,
                 "chunks": n_chunks}  # fmt: skip
        if state_path.exists():
            import json

            old = json.loads(state_path.read_text())
            if old.get("config_sha256") != self.fingerprint:
                raise ConfigError(
                    f"sweep: {self.out_dir} holds a sweep of a different config "
                    "(the config or sweep spec changed); use another --out or delete that folder"
                )
            if old.get("chunk") != chunk:
                raise ConfigError(
                    f"sweep: {self.out_dir} was run with {old.get('chunk')} scenarios per chunk "
                    f"and this run uses {chunk} (another device count?); use another --out"
                )
        elif writer:
            write_json(state_path, state)
        return np.asarray([self.path(c).exists() for c in range(n_chunks)], bool)

    def save(self, c: int, arrays: dict[str, np.ndarray]) -> None:
        write_npz(self.path(c), arrays)

    def load(self, c: int) -> dict[str, np.ndarray]:
        return read_npz(self.path(c))[0]


def run_batch(
    base: ScenarioParams,
    axes,
    values: np.ndarray,
    settings: SimSettings,
    *,
    chunk_size: int = 1024,
    store: ChunkStore | None = None,
    progress: bool = True,
    mesh_devices=None,
    on_chunk=None,
    threads: int | None = None,
    save_trajectories: int = 0,
) -> SweepResult:
    """Run the scenarios ``base`` with ``axes`` set to each row of ``values`` (float64,
    (n, n_axes)), in chunks of ``chunk_size``; with a ``store`` each chunk is written when
    computed and the chunks already there are read instead of computed (resumable).

    ``on_chunk(index, computed)``, if given, is called after each chunk computed by this call
    (and written, with a store): ``index`` of the chunk, ``computed`` so far. An exception
    it raises stops the sweep there; a later call with the same store resumes.

    ``threads``: host threads per device, each running the chunk program on its piece of the
    device's share at once (XLA runs one group program on one core); default one per CPU this
    process may use. The results do not depend on it, bit for bit (each scenario keeps its
    lane). ``save_trajectories``: how many of the first scenarios keep their trajectories.
    """
    t_start = time.perf_counter()
    dtype = settings.dtype
    n = values.shape[0]
    axes = tuple(tuple(a) for a in axes)

    g_w = loop_of(base).group_lanes
    plan = _plan(n, chunk_size, mesh_devices, threads, g_w)
    chunk, n_chunks = plan.chunk, plan.n_chunks
    shared = cast(base, np.dtype(dtype))
    multi = jax.process_count() > 1
    writer = jax.process_index() == 0
    pool = None
    if plan.threads > 1:
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(len(plan.pieces), thread_name_prefix="ara-jax-sweep")
    done = _finished(store, n, chunk, n_chunks, writer, multi)
    bar = Progress(n_chunks, n, enabled=progress and writer)
    skipped = int(done.sum())
    _announce(bar, skipped, n_chunks, store, chunk, settings)
    run = _ChunkRun(
        values, np.dtype(dtype), n, chunk, plan.pieces, plan.width, g_w,
        make_chunk_runner(axes, settings, dtype),
        {d: jax.device_put(shared, d) for _, d in plan.local_devices}, pool, multi,
    )  # fmt: skip
    results: dict[int, dict[str, np.ndarray]] = {}
    computed = n_computed = 0
    t_compute = time.perf_counter()
    try:
        for c in range(n_chunks):
            if done[c]:
                continue
            lo, hi = c * chunk, min(n, (c + 1) * chunk)
            results[c] = arrays = run(c)
            computed += 1
            n_computed += hi - lo
            if store is not None and writer:
                store.save(c, arrays)
            bar.update(skipped + computed, hi - lo, skipped=skipped * chunk)
            if on_chunk is not None:
                on_chunk(c, computed)
    finally:
        if pool is not None:
            pool.shutdown()

    # Gather every chunk (the computed ones and those a previous run finished).
    parts = [results[c] if c in results else store.load(c) for c in range(n_chunks)]
    metrics = {k: np.concatenate([p[k] for p in parts], axis=0) for k in parts[0]}
    status = _status(metrics["diverged"], metrics["nonfinite"])
    wall = time.perf_counter() - t_start
    elapsed = time.perf_counter() - t_compute
    rate = n_computed / elapsed if n_computed and elapsed > 0 else 0.0
    k = min(save_trajectories, n)
    traj = _trajectories(values[:k], axes, shared, settings) if k > 0 and writer else None
    return SweepResult(
        values, metrics, status, wall, rate, traj, store.out_dir if store else None, computed,
        skipped, scenarios_computed=n_computed, metric_names=loop_of(base).metric_names,
    )  # fmt: skip


def _finished(store, n: int, chunk: int, n_chunks: int, writer: bool, multi: bool) -> np.ndarray:
    """Which chunks a store already holds (n_chunks,) bool (none without a store); the first
    process's answer for every process of a multi-process run."""
    done = np.zeros(n_chunks, bool)
    if store is not None:
        done = store.open(n, chunk, n_chunks, writer)
        if multi:
            from jax.experimental import multihost_utils

            done = np.asarray(multihost_utils.broadcast_one_to_all(done))
    return done


def _announce(bar, skipped: int, n_chunks: int, store, chunk: int, settings) -> None:
    """Say what the sweep will do: nothing (all on disk), resume, and compile."""
    if skipped == n_chunks:
        bar.note(f"already finished: all {n_chunks} chunks are on disk in {store.chunk_dir}/")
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


class _ChunkRun(NamedTuple):
    """One chunk's computation: its rows of ``values`` cut into the plan's ``pieces`` (each
    ``(start, size, device)``, ``width`` lanes, groups of ``g_w``), each piece run by
    ``runner`` on its device (``on_device``: the shared tree there), on a host thread of
    ``pool`` where there is one; the results gathered across processes where ``multi``."""

    values: np.ndarray
    dtype: np.dtype
    n: int
    chunk: int
    pieces: list
    width: int
    g_w: int
    runner: Any
    on_device: dict
    pool: Any
    multi: bool

    def __call__(self, c: int) -> dict[str, np.ndarray]:
        """Chunk ``c``'s entries, each (scenarios of the chunk, ...)."""
        n, chunk, g_w = self.n, self.chunk, self.g_w
        lo, hi = c * chunk, min(n, (c + 1) * chunk)
        idx = np.arange(lo, lo + chunk)
        idx = np.minimum(idx, n - 1)  # pad the last chunk by repeating its last scenario
        rows = self.values[idx].astype(self.dtype)

        def piece(start, size, d):
            lanes = _lanes(rows, start, size, lo + start, self.width, g_w)
            return self.runner(jax.device_put(lanes, d), self.on_device[d])

        if self.pool is None:  # dispatched asynchronously: the devices run at once
            outs = [piece(*pc) for pc in self.pieces]
        else:  # one host thread a piece: XLA runs each piece's program on its own core
            futures = [
                self.pool.submit(lambda pc: jax.block_until_ready(piece(*pc)), pc)
                for pc in self.pieces
            ]
            outs = [f.result() for f in futures]
        m = jax.tree_util.tree_map(
            lambda *x: np.concatenate(
                [
                    np.asarray(a)[(lo + st) % g_w : (lo + st) % g_w + size]
                    for a, (st, size, _) in zip(x, self.pieces)
                ]  # fmt: skip
            ),
            *outs,
        )
        if self.multi:
            from jax.experimental import multihost_utils

            m = multihost_utils.process_allgather(m, tiled=True)
        m = jax.tree_util.tree_map(lambda x: np.asarray(x)[: hi - lo], m)
        items = m._asdict() if hasattr(m, "_asdict") else m
        return {name: np.asarray(v) for name, v in items.items()}


def _trajectories(values: np.ndarray, axes, shared, settings) -> dict[str, np.ndarray]:
    """The saved samples of the scenarios of ``values`` (k, n_axes), one program over them."""
    dtype = np.dtype(settings.dtype)

    def saved(row, base):
        params = apply_axes(base, axes, row)
        return loop_of(params).samples(params, settings, dtype)

    out = jax.jit(jax.vmap(saved, in_axes=(0, None)))(jnp.asarray(values, dtype), shared)
    return {f: np.asarray(x) for f, x in out.items()}
