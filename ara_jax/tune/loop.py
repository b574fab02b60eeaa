"""The checkpointed run: :func:`optimise` steps a method over K problems of one structure as
one batch, with early stopping on the validation set, a checkpoint every few steps and at an
interrupt, and resumption from it (:class:`TrainState`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .._errors import ConfigError
from ..io.files import mark_out_dir, read_npz, write_npz
from .gradients import gradient_mode
from .methods import AbstractMethod, Stack, _stack
from .pieces import Programs, _compiled
from .problem import TuneProblem

__all__ = [
    "RunSpec",
    "TrainState",
    "optimise",
]


class RunSpec(NamedTuple):
    """How long :func:`optimise` runs: ``steps`` (generations for CMA-ES), early stopping after
    ``patience`` steps without a better validation loss (0: off), a checkpoint every
    ``checkpoint_every`` steps."""

    steps: int = 30
    patience: int = 0
    checkpoint_every: int = 10


# --------------------------------------------------------------------------- the run
class TrainState(NamedTuple):
    """Where a run of :func:`optimise` stands, for each of its K problems: the steps done, each
    problem's history (a dict a step), its best validation loss and parameters (ravelled), the
    steps since it last improved, and whether it is still running (not early-stopped). A state
    is never changed once made (:meth:`record` and :meth:`stop` return new ones, copying what
    they change), so the last finished step's state stays whole whatever interrupts the next:
    what the checkpoint at an interrupt writes."""

    step: int
    histories: list
    best_val: np.ndarray
    best_flat: np.ndarray
    bad: np.ndarray
    active: np.ndarray

    @classmethod
    def start(cls, flat0) -> TrainState:
        K = flat0.shape[0]
        return cls(0, [[] for _ in range(K)], np.full(K, np.inf), np.array(flat0),
                   np.zeros(K, int), np.ones(K, bool))  # fmt: skip

    def record(
        self, step, train_loss, val_loss, flat, grad_norm, wall, patience, step_s=0.0, cpu_s=0.0
    ):
        """Step ``step`` (counted from 1) of every active problem: its history entry (``wall``
        the run's wall time so far, ``step_s`` and ``cpu_s`` this step's wall and CPU time,
        every thread's, in s), its best validation loss and parameters (``flat`` (K, P), the
        candidates), the steps since it improved. Returns the state and the problems whose
        patience ran out (still active: the caller reports, then stops them)."""
        stopped = []
        best_val, best_flat, bad = self.best_val.copy(), self.best_flat.copy(), self.bad.copy()
        histories = [list(h) for h in self.histories]
        for k in np.flatnonzero(self.active):
            if val_loss[k] < best_val[k]:
                best_val[k], best_flat[k], bad[k] = val_loss[k], flat[k], 0
            else:
                bad[k] += 1
            histories[k].append(
                {
                    "step": step,
                    "train_loss": float(train_loss[k]),
                    "val_loss": float(val_loss[k]),
                    "grad_norm": float(grad_norm[k]),
                    "wall_s": wall,
                    "step_s": step_s,
                    "step_cpu_s": cpu_s,
                }
            )
            if patience > 0 and bad[k] >= patience:
                stopped.append(k)
        new = self._replace(
            step=step, histories=histories, best_val=best_val, best_flat=best_flat, bad=bad
        )
        return new, stopped

    def stop(self, ks) -> TrainState:
        """The state with problems ``ks`` no longer active."""
        active = self.active.copy()
        active[list(ks)] = False
        return self._replace(active=active)

    def meta(self, fingerprint: str) -> dict:
        return {
            "hash": fingerprint,
            "step": self.step,
            "histories": self.histories,
            "best_val": self.best_val.tolist(),
            "bad": self.bad.tolist(),
            "active": self.active.tolist(),
        }


def _restore(path: Path, fingerprint: str):
    arrays, meta = read_npz(path)
    if meta["hash"] != fingerprint:
        raise ConfigError(
            f"tune: {path} is from a different config; use another --out or delete it"
        )
    if "histories" not in meta:
        raise ConfigError(
            f"tune: {path} was written by an older ara-jax; delete it or use another --out"
        )
    state = TrainState(
        int(meta["step"]),
        meta["histories"],
        np.asarray(meta["best_val"], float),
        np.array(arrays["best_flat"]),
        np.asarray(meta["bad"], int),
        np.asarray(meta["active"], bool),
    )
    return state, arrays


def optimise(
    problems: list[TuneProblem],
    method: AbstractMethod,
    run: RunSpec,
    out: Path | None = None,
    resume: bool = False,
    progress=print,
    tag: str = "",
    labels: list[str] | None = None,
    on_step=None,
    programs: Programs | None = None,
    keep=None,
):
    """Optimise ``K = len(problems)`` problems of one structure as one batch: K = 1 for a plain
    run, one per node count for a structure search. Each problem keeps its own parameters,
    optimiser state, validation history and early stopping (a stopped problem is no longer
    recorded; the batch goes on while any is active); their losses and gradients are one
    vmapped program over K x (scenarios), which on small training sets costs little more than
    one (docs/tuning.md). Each result is the problem's own run, as if tuned alone: to rounding
    for the gradient; CMA-ES samples from the same seed, equal in float64, while in float32 the
    populations drift apart once the covariance adapts (tests, docs/tuning.md).

    With ``out``, a checkpoint ``out/checkpoint{tag}.npz`` every ``run.checkpoint_every`` steps,
    at an early stop and at the end; ``resume`` continues from it. ``on_step(step)``, if given,
    is called after each step (and its checkpoint), as brax's ``progress_fn``: an exception it
    raises stops the run there, after the checkpoint of the last finished step (Ctrl-C too).
    ``keep(fn)``, if given, is called with a function that writes that checkpoint from any
    thread (and returns a line to say, or None when there is nothing newer than the one on disk)
    when the loop starts, and with None when it ends: for an interrupt handler that cannot wait
    for the step in progress to come back.

    Returns ``([(best theta, history, best validation loss)] per problem, timing dict)``.
    """
    first, K = problems[0], len(problems)
    labels = labels or [""] * K
    if len({p.structure for p in problems}) != 1:  # node counts differ only in values
        raise RuntimeError("tune: problems batched together must share their structure")
    stack, train, val = _stacked(problems, programs)
    ckpt_path = out / f"checkpoint{tag}.npz" if out is not None else None
    if out is not None:
        mark_out_dir(out)
    h = "".join(p.fingerprint for p in problems)
    aux, mstate, timing = _compile_and_time(first, method, stack, train, progress)

    ts = TrainState.start(stack.flat0)
    if resume and ckpt_path is not None and ckpt_path.exists():
        ts, arrays = _restore(ckpt_path, h)
        mstate = method.load(aux, mstate, arrays, stack)
        progress(f"resumed from step {ts.step}")
    elif resume:
        progress(f"no checkpoint{tag}.npz in {out}: starting from step 1")

    last = [hist[-1]["wall_s"] for hist in ts.histories if hist]
    t_start = time.perf_counter() - (max(last) if last else 0.0)
    ck = _Checkpoint(ckpt_path, method, stack, h, ts, mstate)
    if keep is not None:
        keep(ck.write_newer)
    try:
        for step in range(ts.step, run.steps):
            if not ts.active.any():
                break
            t_step, cpu_step = time.perf_counter(), time.process_time()
            mstate, loss, gnorm, cand = method.step(aux, mstate, stack, train)
            loss = np.asarray(loss, float)
            vloss = np.asarray(method.validation(aux, stack, cand, val, train), float)
            now = time.perf_counter()
            wall, step_s, cpu_s = now - t_start, now - t_step, time.process_time() - cpu_step
            flat = np.asarray(stack.ravel_k(cand))
            ts, stopped = ts.record(
                step + 1, loss, vloss, flat, gnorm, wall, run.patience, step_s, cpu_s
            )
            _report(progress, step, run, tag, labels, method, ts, loss, vloss, gnorm, step_s)
            _report_stops(progress, stopped, labels, run.patience)
            ts = ts.stop(stopped)
            ck.done = (ts, mstate)  # one assignment: an interrupt sees this step whole or not
            if ckpt_path is not None and (
                (step + 1) % run.checkpoint_every == 0 or stopped or step + 1 == run.steps
            ):
                ck.save(ts, mstate)
            if on_step is not None:
                on_step(step + 1)
    except BaseException:
        # Ctrl-C, or an exception from on_step: the steps finished since the last checkpoint are
        # in memory; write them, then let the exception go on.
        line = ck.write_newer()
        if line:
            progress(line)
        raise
    finally:
        if keep is not None:
            keep(None)
    ts = ck.done[0]
    best = [stack.unravel(jnp.asarray(ts.best_flat[i])) for i in range(K)]
    results = [
        ({k: np.asarray(v) for k, v in b.items()}, ts.histories[i], float(ts.best_val[i]))
        for i, b in enumerate(best)
    ]
    return results, timing


def _stacked(problems: list[TuneProblem], programs):
    """``(stack, train, validate)``: the K problems' compiled programs, parameters and
    flattening (:class:`Stack`) and their training and validation batches, stacked."""
    first, K = problems[0], len(problems)
    loss_j, vg_j, pop_j = _compiled(first, stacked=K, programs=programs)
    train = _stack([p.batches["train"] for p in problems])
    val = _stack([p.batches["validate"] for p in problems])
    theta0s = [{k: jnp.asarray(v, first.dtype) for k, v in p.theta0.items()} for p in problems]
    theta0 = _stack(theta0s)
    unravel = ravel_pytree(theta0s[0])[1]
    ravel_k = jax.vmap(lambda t: ravel_pytree(t)[0])
    unravel_k = jax.vmap(unravel)
    flat0 = ravel_k(theta0)  # (K, P)
    return Stack(K, loss_j, vg_j, pop_j, theta0, flat0, unravel, ravel_k, unravel_k), train, val


def _compile_and_time(first: TuneProblem, method: AbstractMethod, stack, train, progress):
    """``(aux, method state, timing)``: the method started, and what its steps evaluate (the
    loss, or CMA-ES's population: :meth:`AbstractMethod.evaluation`) compiled and timed on the
    training batch; for a gradient method its gradient too, and the loss beside it for their
    ratio. Only the programs the steps run are compiled (a CMA-ES run compiled the loss of a
    single candidate for the timing alone: 17-32 s of the demo's tuning, cold)."""
    K = stack.K
    timing: dict[str, Any] = {"problems_batched": K}

    def clock(fn):
        """(first call, second call) wall times: compile plus run, then run."""
        out = []
        for _ in range(2):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(train))
            out.append(time.perf_counter() - t0)
        return out

    aux, mstate = method.init(stack)
    what, evaluate = method.evaluation(aux, mstate, stack)
    progress(f"compiling {what} ({first.settings.n_steps} steps a scenario) ...")
    timing["compile_forward_s"], timing["forward_s"] = clock(evaluate)
    if method.uses_gradient:
        mode = gradient_mode(first, K)
        progress(f"compiling its gradient ({mode} mode) ...")
        timing["compile_gradient_s"], timing["gradient_s"] = clock(
            lambda b: stack.value_and_grad(stack.theta0, b)
        )
        timing["gradient_over_forward"] = timing["gradient_s"] / timing["forward_s"]
        timing["gradient_mode"] = mode
        timing["n_params"] = int(stack.flat0.shape[1])
    return aux, mstate, timing


def _report(progress, step, run, tag, labels, method, ts, loss, vloss, gnorm, step_s) -> None:
    """The progress line of one step: its losses (and gradient norm), or with several problems
    each active one's validation loss."""
    took = f"  {step_s:.2f} s"
    if len(labels) == 1:
        progress(
            f"{tag.strip('_') + ' ' if tag else ''}step {step + 1}/{run.steps}  "
            f"train {loss[0]:.6g}  val {vloss[0]:.6g}"
            + (f"  |grad| {gnorm[0]:.3g}" if method.uses_gradient else "")
            + took
        )
    else:
        progress(
            f"step {step + 1}/{run.steps}  val "
            + "  ".join(f"{labels[k]} {vloss[k]:.4g}" for k in np.flatnonzero(ts.active))
            + took
        )


def _report_stops(progress, stopped, labels, patience: int) -> None:
    """A line for each problem stopped early at this step."""
    for k in stopped:
        progress(
            f"{labels[k] + ': ' if labels[k] else ''}early stop: validation loss did "
            f"not improve for {patience} steps"
        )


class _Checkpoint:
    """The loop's checkpoint file: ``done`` the last finished step's ``(TrainState, method
    state)``, ``saved`` the step on disk. :meth:`save` writes a step; :meth:`write_newer`
    writes ``done`` where it is newer than the file, from any thread (an interrupt handler),
    and returns the line to say, or None."""

    def __init__(self, path, method, stack, fingerprint, ts, mstate):
        self.path, self.method, self.stack, self.fingerprint = path, method, stack, fingerprint
        self.done, self.saved = (ts, mstate), ts.step

    def save(self, ts: TrainState, mstate) -> None:
        arrays = self.method.save(mstate, self.stack)
        arrays["best_flat"] = ts.best_flat
        write_npz(self.path, arrays, ts.meta(self.fingerprint))
        self.saved = ts.step

    def write_newer(self) -> str | None:
        ts_d, mstate_d = self.done
        if self.path is None or ts_d.step <= self.saved:
            return None
        self.save(ts_d, mstate_d)
        return (
            f"interrupted after step {ts_d.step}: checkpoint {self.path.name} written; "
            f"--resume continues from step {ts_d.step + 1}"
        )
