"""Tuning: the loss over batched scenario sets, and the methods that minimise it.

Both methods minimise the same loss over the same batched scenario sets::

    L = aggregate over scenarios of [ tracking + w_tau int |tau|^2 dt + w_tv TV(tau) ]

where tracking is ``int_{loss_from}^T |e|^2 dt`` (the loop's settle time is the training
settings' ``settle_time``, so that the start-up transient, which the reaching gains set, does
not drown what the RBF structure does) or ``int_0^T t |e|^2 dt`` (``weighting = "time"``, ITSE);
the aggregate is the mean, the worst case or the CVaR (the mean of the worst ``cvar_alpha``
fraction, :func:`aggregate`), or the no-regret objective (``"regret"``, :func:`regret`): each
joint's loss over a baseline's on the same scenario (the baseline's computed once, a
:class:`Scored` batch), their mean plus a penalty on every ratio above 1. A diverged scenario
costs ``divergence_penalty (1 + (T - t_div) / T)`` plus its tracking term up to its last good
state, which keeps a gradient.

A :class:`TuneProblem` is typed all the way down: its tuned parameters (``ara_jax.tune.params``:
accessors on the scenario tree, each through a transform), its scenario sets (batched
:class:`~ara_jax.sim.params.ScenarioParams`), its :class:`~ara_jax.sim.SimSettings` and its
:class:`LossSpec`. The methods share the ``init``/``step`` shape of optax's transformations
(:class:`GradientMethod`: any optax optimiser, the gradient by forward mode for few parameters or
reverse mode through the discrete adjoint of the fixed-step loop, :func:`simulate_batch` with
``DiscreteAdjoint()``; :class:`CMAESMethod`: evosax's CMA-ES, the population as one batch), and
:func:`optimise` runs either over ``K`` problems of one structure at once, with early stopping on
the validation set and checkpoints to resume from. Every evaluation of a batch (a population,
the validation set, a gradient) runs in the problem's ``pieces`` on the host's threads
(:class:`Programs`), each scenario's loss and gradient aggregated over the whole batch after, so
the results do not depend on the number of threads. The configuration layer
(``ara_jax.config.tune``) makes the problems and the method from ``[tune]``.
"""

from __future__ import annotations

import abc
import time
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .._errors import ConfigError
from ..io.files import mark_out_dir, read_npz, write_npz
from ..sim.free_flight import ee_error, free_outcome
from ..sim.params import ScenarioParams, build, build_free
from ..sim.simulate import AbstractAdjoint, DiscreteAdjoint, SimSettings, simulate_batch
from .params import AbstractParam, apply_params

__all__ = [
    "LossSpec",
    "RunSpec",
    "TrainState",
    "TuneProblem",
    "AbstractMethod",
    "GradientMethod",
    "CMAESMethod",
    "Programs",
    "optimise",
    "aggregate",
    "regret",
    "Scored",
    "free_loss",
    "forward_value_and_grad",
    "gradient_mode",
    "AbstractGradient",
    "AutoGradient",
    "ForwardGradient",
    "ReverseGradient",
    "GRADIENT_MODES",
    "AGGREGATES",
    "LOSS_WEIGHTINGS",
    "PIECES",
    "MIN_LANES",
    "MIN_LANES_GRADIENT",
    "split",
]

AGGREGATES = ("mean", "max", "cvar", "regret")
LOSS_WEIGHTINGS = ("uniform", "time")

#: How many pieces each batch of scenarios is cut into by default (``tune.pieces``). The pieces
#: run on the host's threads at once, one program call each, and their per-scenario losses (and
#: gradients) are aggregated over the whole batch after: the result depends on the cut (XLA's
#: vector code may round a lane differently at another batch width), never on the threads.
PIECES = 8


class LossSpec(NamedTuple):
    """The loss's terms: ``weighting`` "uniform" (from the settle time) or "time" (ITSE), the
    weights of ``int |tau|^2 dt`` (1/(N m)^2 s) and of the torque's total variation (1/(N m)),
    the penalty of a diverged scenario, and the ``aggregate`` over scenarios (mean, max, cvar
    at ``cvar_alpha``, or regret against a baseline with the hinge's ``regret_weight``:
    :func:`regret`)."""

    weighting: str = "uniform"
    weight_torque: float = 1e-8
    weight_variation: float = 1e-9
    divergence_penalty: float = 1.0
    aggregate: str = "mean"
    cvar_alpha: float = 0.25
    regret_weight: float = 10.0


class Scored(NamedTuple):
    """A scenario set with a baseline's losses on it, what the regret objective evaluates:
    ``scenarios`` the batched tree (leaves (B, ...)), ``baseline`` (B, J) the baseline's loss of
    each part of each scenario (:meth:`TuneProblem.parts_fn`: a joint each on a prescribed base,
    the end effector on a free one), computed once before tuning."""

    scenarios: ScenarioParams
    baseline: Any


class RunSpec(NamedTuple):
    """How long :func:`optimise` runs: ``steps`` (generations for CMA-ES), early stopping after
    ``patience`` steps without a better validation loss (0: off), a checkpoint every
    ``checkpoint_every`` steps."""

    steps: int = 30
    patience: int = 0
    checkpoint_every: int = 10


# --------------------------------------------------------------------------- the problem
class TuneProblem:
    """The loss of one problem as a function of the unconstrained parameters ``theta`` (a dict
    of arrays, an entry per tuned parameter's name).

    ``params``: the tuned parameters; ``base``: the training set's base tree (its values are
    where ``theta`` starts); ``batches``: ``{"train": tree, "validate": tree}``, each leaf (B, ...)
    in ``settings.dtype``; ``gradient``: how the loss is differentiated (an
    :class:`AbstractGradient`, :class:`AutoGradient` by default); ``fingerprint``: what
    a checkpoint must match to be resumed (a hash of whatever defines the problem);
    ``loss_from``: the time (s) the tracking term starts, as recorded; ``pieces``: how many
    pieces every batch is cut into (:func:`split`; the results depend on it, not on the threads
    that run the pieces), each of at least ``min_lanes`` trajectories (:data:`MIN_LANES`,
    :data:`MIN_LANES_GRADIENT` for the gradient's; one given value sets both).
    """

    def __init__(
        self,
        params: tuple[AbstractParam, ...],
        base: ScenarioParams,
        batches: dict[str, ScenarioParams],
        settings: SimSettings,
        loss: LossSpec | None = None,
        gradient: AbstractGradient | None = None,
        fingerprint: str = "",
        loss_from: float = 0.0,
        pieces: int = PIECES,
        min_lanes: int | None = None,
    ):
        if int(pieces) < 1:
            raise ValueError(f"pieces: expected an integer >= 1, got {pieces!r}")
        self.params = tuple(params)
        self.pieces = int(pieces)
        self.min_lanes = MIN_LANES if min_lanes is None else max(1, int(min_lanes))
        self.min_lanes_gradient = (
            MIN_LANES_GRADIENT if min_lanes is None else max(1, int(min_lanes))
        )
        self.settings = settings
        self.dtype = settings.dtype
        self.loss = loss if loss is not None else LossSpec()
        self.gradient = gradient if gradient is not None else AutoGradient()
        self.fingerprint = fingerprint
        self.loss_from = loss_from
        self.theta0 = {p.name: np.asarray(p.init(base), float) for p in self.params}
        self.batches = dict(batches)

    def decode(self, theta, tree: ScenarioParams) -> ScenarioParams:
        """One scenario's tree with the parameters ``theta`` written in."""
        return apply_params(self.params, theta, tree)

    @property
    def structure(self):
        """What this problem's programs are specialised to: the training set's tree structure
        (its static fields and absent tables) and leaf shapes. Problems of one structure (node
        counts: only their masks and values differ) share programs and batch together."""
        leaves, treedef = jax.tree_util.tree_flatten(self.batches["train"])
        return treedef, tuple(np.shape(x) for x in leaves)

    def parts_fn(self, adjoint: AbstractAdjoint | None = None, per_lane: bool = False):
        """``parts(theta, scenarios) -> (B, J)``: each scenario's loss split into its parts
        (pure, jittable): on a prescribed base a joint each (the joint's tracking and torque
        terms, a divergence's penalty shared equally), on a free base one (the end effector's,
        :func:`free_loss`). ``scenarios``: a batched tree (never :class:`Scored`). ``adjoint``
        and ``per_lane`` as for :meth:`losses_fn`."""
        spec, settings, dtype, params = self.loss, self.settings, self.dtype, self.params
        T = settings.t_final

        def per_scenario(m):
            track = m.te2_integral if spec.weighting == "time" else m.e2_settled_integral
            share = spec._replace(divergence_penalty=spec.divergence_penalty / track.shape[0])
            tau2, tv = m.rms_torque**2 * T, m.torque_variation * T
            return _combined(share, T, track, tau2, tv, m.diverged, m.t_diverged)

        def parts(theta, batch):
            one = lambda th, t: build(apply_params(params, th, t), dtype)  # noqa: E731
            scenarios = jax.vmap(one, in_axes=(0 if per_lane else None, 0))(theta, batch)
            return jax.vmap(per_scenario)(simulate_batch(scenarios, settings, adjoint))

        def free_parts(theta, batch):
            def one(th, t):
                sc = build_free(apply_params(params, th, t), dtype)
                return free_loss(sc, settings, spec)[None]

            return jax.vmap(one, in_axes=(0 if per_lane else None, 0))(theta, batch)

        return free_parts if self.flies else parts

    def losses_fn(self, adjoint: AbstractAdjoint | None = None, per_lane: bool = False):
        """``losses(theta, batch) -> (B,)``: each scenario's loss (pure, jittable): the sum of
        its terms (the joints' summed, as :meth:`parts_fn` splits them), or with
        ``aggregate = "regret"`` its :func:`regret`
        against the baseline that the batch carries (a :class:`Scored` batch).

        ``adjoint``: how reverse mode differentiates the loop (:func:`simulate_batch`).
        ``per_lane``: ``theta``'s leaves carry the batch axis too (``(B, ...)``, scenario ``i``
        built with ``theta[i]``): reverse mode through it gives every scenario's own gradient
        in one backward pass (the vjp of ones).
        """
        spec = self.loss
        if spec.aggregate == "regret":
            parts, w = self.parts_fn(adjoint, per_lane), spec.regret_weight
            return lambda theta, b: regret(parts(theta, b.scenarios), b.baseline, w)
        settings, dtype, params = self.settings, self.dtype, self.params
        T = settings.t_final

        def per_scenario(m):
            if spec.weighting == "time":
                track = jnp.sum(m.te2_integral)
            else:
                track = jnp.sum(m.e2_settled_integral)
            tau2 = jnp.sum(m.rms_torque**2) * T
            tv = jnp.sum(m.torque_variation) * T
            return _combined(spec, T, track, tau2, tv, m.diverged, m.t_diverged)

        def losses(theta, batch):
            one = lambda th, t: build(apply_params(params, th, t), dtype)  # noqa: E731
            scenarios = jax.vmap(one, in_axes=(0 if per_lane else None, 0))(theta, batch)
            return jax.vmap(per_scenario)(simulate_batch(scenarios, settings, adjoint))

        def free_losses(theta, batch):
            def one(th, t):
                return free_loss(build_free(apply_params(params, th, t), dtype), settings, spec)

            return jax.vmap(one, in_axes=(0 if per_lane else None, 0))(theta, batch)

        return free_losses if self.flies else losses

    @property
    def flies(self) -> bool:
        """Whether the scenarios are a free base's (the whole robot's loop, its loss the end
        effector's error: :func:`free_loss`)."""
        train = self.batches["train"]
        return (train.scenarios if isinstance(train, Scored) else train).base.flies

    def loss_fn(self, adjoint: AbstractAdjoint | None = None):
        """``loss(theta, batch)``: the aggregate loss over a batch of trees, in one program
        (pure, jittable): :meth:`losses_fn` aggregated. The tuner evaluates the same sum in
        pieces (:func:`_compiled`); this whole-batch form is for one's own loops and the
        gradient-cost measurements."""
        losses, spec = self.losses_fn(adjoint), self.loss
        return lambda theta, batch: aggregate(losses(theta, batch), spec.aggregate, spec.cvar_alpha)


def free_loss(sc, settings: SimSettings, spec: LossSpec):
    """One free-base scenario's loss (docs/free_flight.md §12), from its saved samples (every
    ``settings.save_dt``): the tracking term is the end effector's squared error
    (:func:`~ara_jax.sim.free_flight.ee_error`, m^2 s) summed over the samples from the settle
    time (or weighted by time from 0: ITSE), the torque terms the arm's ``int |tau|^2 dt`` and
    its total variation over the samples; a diverged run (a non-finite state, past
    ``sim.tilt_bound`` or ``sim.position_bound``) costs the penalty ``(1 + (T - t_div) / T)``
    plus its tracking term, as on a prescribed base."""
    m, tr = free_outcome(sc, settings)
    h = settings.save_dt
    e2 = ee_error(tr, sc) ** 2
    if spec.weighting == "time":
        track = jnp.sum(tr.t * e2) * h
    else:
        track = jnp.sum(jnp.where(tr.t >= settings.settle_time - 1e-9, e2, 0.0)) * h
    tau2 = jnp.sum(tr.tau**2) * h
    tv = jnp.sum(jnp.abs(jnp.diff(tr.tau, axis=0)))
    return _combined(spec, settings.t_final, track, tau2, tv, m["diverged"] > 0, m["t_diverged"])


def _combined(spec: LossSpec, T: float, track, tau2, tv, diverged, t_diverged):
    """One scenario's loss from its terms (either loop's): ``track + w_tau tau2 + w_tv tv``, or
    where it ``diverged`` the penalty ``divergence_penalty (1 + (T - t_diverged) / T)`` plus its
    tracking term up to its last good state."""
    L = jnp.nan_to_num(track + spec.weight_torque * tau2 + spec.weight_variation * tv)
    early = (T - jnp.nan_to_num(t_diverged, nan=T)) / T
    L_div = spec.divergence_penalty * (1.0 + early) + jnp.nan_to_num(track)
    return jnp.where(diverged, L_div, L)


def regret(parts, baseline, weight: float = 10.0):
    """Each scenario's no-regret loss (B,) from its parts' losses ``parts`` (B, J) and the
    baseline's on the same scenarios ``baseline`` (B, J): with ``r = parts / baseline`` (each
    joint's loss as a fraction of what the baseline gains give there), ``mean_j r + weight
    mean_j max(0, r - 1)``. 1 where the gains are the baseline's; below 1 where they are better
    on average; every part that is worse than the baseline costs ``1 + weight`` times its
    excess, so that the optimiser is pushed to be no worse anywhere before being better on
    average. Its mean over scenarios is the ``"regret"`` aggregate."""
    tiny = jnp.finfo(jnp.result_type(parts)).tiny
    r = parts / jnp.maximum(baseline, tiny)
    return jnp.mean(r, axis=-1) + weight * jnp.mean(jnp.maximum(r - 1.0, 0.0), axis=-1)


def aggregate(losses, kind: str = "mean", alpha: float = 0.25):
    """One number from per-scenario losses (B,): their mean, their maximum, or their CVaR
    (``"regret"``: the mean of the scenarios' :func:`regret` losses).

    CVaR at ``alpha``: the mean of the worst ``m = alpha B`` scenarios, the ``floor(m) + 1``-th
    worst counted with the weight ``m - floor(m)`` (so it moves continuously with alpha); when
    ``m <= 1`` that is the worst scenario alone, so on a small set CVaR is the maximum. alpha = 1
    is the mean. Gradients flow to the scenarios counted, as they do for the maximum."""
    if kind in ("mean", "regret"):
        return jnp.mean(losses)
    if kind == "max":
        return jnp.max(losses)
    if kind != "cvar":
        raise ValueError(f"aggregate: expected mean, max, cvar or regret, got {kind!r}")
    B = losses.shape[0]
    m = max(alpha * B, 1.0)
    k = int(np.floor(m + 1e-9))
    worst = jnp.sort(losses)[::-1]
    total = jnp.sum(worst[:k])
    if k < B:
        total = total + (m - k) * worst[k]
    return total / m


#: The fewest trajectories a piece runs (unless the batch has fewer): a program call on fewer
#: lanes than the vector width costs about what a wider one does (measured on the actuated
#: study's validation set, 5 problems x 4 scenarios: cut into 4 pieces of 5 lanes it took 2.5 s
#: a step more than whole).
MIN_LANES = 8
#: The same for the gradient's pieces: on ``tune_paper.toml``'s 16 scenarios (reverse mode, 80
#: parameters) two pieces of 8 took 1.41 s a step on one thread against 0.51 s for the batch
#: whole, so that two threads (0.48 s) gained nothing over one call; below 16 lanes the
#: gradient is not cut.
MIN_LANES_GRADIENT = 16


def split(n: int, pieces: int, lanes: int = 1, min_lanes: int = MIN_LANES) -> tuple[int, int]:
    """``(scenarios a piece, number of pieces)`` for a batch of ``n`` scenarios, each ``lanes``
    trajectories (the problems stacked times the candidates), cut into at most ``pieces``:
    equal pieces of ``ceil(n / min(n, pieces))`` scenarios, at least ``min_lanes``
    trajectories each, the last padded with copies of the batch's last scenario (dropped before
    the aggregate). A function of the problem alone: the cut never depends on the threads."""
    per = -(-n // max(1, min(n, pieces)))
    per = min(n, max(per, -(-min_lanes // max(1, lanes))))
    return per, -(-n // per)


class Programs:
    """The tuner's compiled programs of one run (the caller makes one and hands it down):
    problems of one structure share an entry, so a structure search builds one program for
    every node count; ``built`` counts the entries made. Nothing is kept between runs in the
    process (JAX's persistent compilation cache reuses their compilation).

    ``threads``: host threads running a batch's pieces at once (default one per CPU in this
    process's affinity mask, as sweeps); XLA's CPU runtime runs one program call on one core,
    so a batch evaluated whole keeps one core busy however many the machine has."""

    def __init__(self, threads: int | None = None):
        from ..batch.run import cpu_threads

        self.entries: dict = {}
        self.threads = cpu_threads() if threads is None else int(threads)
        if self.threads < 1:
            raise ValueError(f"threads: expected an integer >= 1, got {threads!r}")

    @property
    def built(self) -> int:
        return len(self.entries)

    def map(self, fn, args: list) -> list:
        """``[fn(*a) for a in args]``, finished, on up to ``threads`` host threads; in order."""
        if self.threads == 1 or len(args) == 1:
            return jax.block_until_ready([fn(*a) for a in args])
        from concurrent.futures import ThreadPoolExecutor

        n = min(self.threads, len(args))
        with ThreadPoolExecutor(n, thread_name_prefix="ara-jax-tune") as pool:
            futures = [pool.submit(lambda a: jax.block_until_ready(fn(*a)), a) for a in args]
            return [f.result() for f in futures]


def _piece(batch, axis: int, lo: int, per: int, n: int):
    """Scenarios ``lo : lo + per`` of a batch (NumPy leaves) along ``axis``, past ``n - 1``
    copies of the last."""
    idx = np.minimum(np.arange(lo, lo + per), n - 1)
    return jax.tree_util.tree_map(lambda x: np.take(x, idx, axis=axis), batch)


def _compiled(problem: TuneProblem, stacked: int | None = None, programs: Programs | None = None):
    """``(loss, value_and_grad, population loss)`` of ``(theta, batch)``, shared through
    ``programs`` by problems of one structure (node counts differ only in traced masks and
    values).

    Each evaluates the batch in ``problem.pieces`` pieces (:func:`split`), one jitted call a
    piece on ``programs``' threads, then aggregates the pieces' per-scenario losses over the
    whole batch in one more program; the gradient is every scenario's gradient weighted by the
    aggregate's derivative with respect to its loss (the mean's 1/B, the CVaR's weights of the
    scenarios counted), summed in one fixed order. The cut is the problem's and the sum's order
    the cut's: the results are the same bit for bit whatever the number of threads.

    ``stacked = K``: the three take a leading axis over K problems (the parameters and scenario
    sets of K node counts, evaluated as one batch); the population loss then maps
    ``(K, P, ...)`` parameters to ``(K, P)`` losses.
    """
    programs = programs if programs is not None else Programs()
    mode = problem.gradient.resolve(problem, stacked or 1)
    key = (
        problem.structure,
        tuple((k, np.shape(v)) for k, v in sorted(problem.theta0.items())),
        np.dtype(problem.dtype).name,
        problem.settings,
        problem.params,
        problem.loss,
        mode,
        problem.pieces,
        problem.min_lanes,
        problem.min_lanes_gradient,
    )
    if key not in programs.entries:
        spec, losses = problem.loss, problem.losses_fn()

        def agg(L):
            return aggregate(L, spec.aggregate, spec.cvar_alpha)

        def agg_vg(L, J):
            value, w = jax.value_and_grad(agg)(L)
            return value, jax.tree_util.tree_map(lambda j: jnp.tensordot(w, j, axes=1), J)

        raw = {
            "losses": losses,  # (theta, batch) -> (b,)
            "scenario_vg": mode.scenario_value_and_grad(problem),  # -> ((b,), leaves (b, ...))
            "population": jax.vmap(losses, in_axes=(0, None)),  # (P, ...) -> (P, b)
            "agg": agg,
            "agg_vg": agg_vg,
            "agg_population": jax.vmap(agg),
        }
        programs.entries[key] = {"raw": raw, "by_k": {}}
    entry = programs.entries[key]
    if stacked not in entry["by_k"]:
        raw = entry["raw"]
        if stacked is None:
            jit = {name: jax.jit(f) for name, f in raw.items()}
        else:
            one_arg = ("agg", "agg_population")  # of the losses alone; the rest (theta, batch)
            jit = {n: _lift(f, (0,) if n in one_arg else (0, 0), stacked) for n, f in raw.items()}
        cut = (problem.pieces, problem.min_lanes, problem.min_lanes_gradient)
        entry["by_k"][stacked] = _piecewise(jit, cut, stacked is not None, programs)
    return entry["by_k"][stacked]


def _piecewise(jit: dict, cut: tuple[int, int, int], stacked: bool, programs: Programs):
    """The three evaluations over a batch cut into pieces (:func:`_compiled`); ``jit`` the
    per-piece and aggregating programs, ``cut`` the problem's ``(pieces, min_lanes,
    min_lanes_gradient)``, ``stacked`` whether arguments lead with a K axis."""
    ax = 1 if stacked else 0  # the scenario axis of the batch's leaves and of per-scenario outputs

    def run(prog, theta, batch, out_ax, min_lanes=cut[1]):
        batch = jax.tree_util.tree_map(np.asarray, batch)
        n = jax.tree_util.tree_leaves(batch)[0].shape[ax]
        lead = jax.tree_util.tree_leaves(theta)[0].shape[:out_ax]  # K and P where they are
        per, m = split(n, cut[0], int(np.prod(lead, dtype=int)), min_lanes)
        outs = programs.map(prog, [(theta, _piece(batch, ax, i * per, per, n)) for i in range(m)])
        cat = lambda *x: np.concatenate([np.asarray(a) for a in x], axis=out_ax)  # noqa: E731
        whole = jax.tree_util.tree_map(cat, *outs)
        return jax.tree_util.tree_map(lambda x: np.take(x, np.arange(n), axis=out_ax), whole)

    def loss(theta, batch):
        return jit["agg"](run(jit["losses"], theta, batch, ax))

    def value_and_grad(theta, batch):
        return jit["agg_vg"](*run(jit["scenario_vg"], theta, batch, ax, cut[2]))

    def population(thetas, batch):
        return jit["agg_population"](run(jit["population"], thetas, batch, ax + 1))

    return loss, value_and_grad, population


def _lift(fn, in_axes, k: int, jitted=None):
    """``fn`` over a leading axis of ``k`` problems (``in_axes`` as for ``jax.vmap``): jitted
    ``vmap`` for ``k > 1``; for ``k = 1``, ``fn`` itself (``jitted``, or jitted here) on the
    arguments without that axis, its outputs given it back. One program without the batch axis
    compiles faster (14 s against 19 s for the shipped study's reverse-mode gradient) and
    keeps a plain run's arithmetic exactly as it was."""
    if k > 1:
        return jax.jit(jax.vmap(fn, in_axes=in_axes))
    jf = jitted or jax.jit(fn)

    def one(*args):
        args = [
            a if ax is None else jax.tree_util.tree_map(lambda x: x[0], a)
            for a, ax in zip(args, in_axes)
        ]
        return jax.tree_util.tree_map(lambda x: x[None], jf(*args))

    return one


# Measured crossovers (experiments/gradient_cost.py, 2-core CPU, docs/tuning.md): forward mode
# costs about 1 + 0.75 k forward passes for k parameters on 16 scenarios and 1 + 1.9 k on 256;
# the discrete adjoint 11x and 5.3x whatever k. So forward mode up to 12 parameters on small
# training sets, up to 2 on large ones.
def forward_value_and_grad(loss):
    """``(value, gradient)`` of ``loss(theta, numeric)`` by forward mode: one tangent per scalar
    parameter, batched, with the primal computed once. Cheaper than reverse mode for few
    parameters on small batches (measured: 4.7x against 11x a forward pass for 5 parameters,
    docs/tuning.md)."""

    def vg(theta, numeric):
        val, jac, unravel = _tangents(lambda th: loss(th, numeric), theta)
        return val, unravel(jac)

    return vg


def _tangents(f, theta):
    """``(f(theta), the tangents (P, ...) of f along each scalar of theta, theta's unravel)``:
    forward mode, one batched ``jax.jvp`` with the primal computed once."""
    flat, unravel = ravel_pytree(theta)
    g = lambda x: f(unravel(x))  # noqa: E731
    basis = jnp.eye(flat.size, dtype=flat.dtype)
    val, jac = jax.vmap(lambda v: jax.jvp(g, (flat,), (v,)), out_axes=(None, 0))(basis)
    return val, jac, unravel


FORWARD_MAX_PARAMS = {"small": 12, "large": 2}
SMALL_BATCH = 64


class AbstractGradient(eqx.Module):
    """How the tuner differentiates its loss, as diffrax passes ``adjoint=...``:
    :meth:`scenario_value_and_grad` makes ``(theta, batch) -> (losses, gradients)`` of every
    scenario of a batch for a problem;
    :meth:`resolve` is the concrete way for a problem run ``n_stacked`` at a time (itself, but
    for :class:`AutoGradient`); ``name`` is what the tuner's timing records."""

    name: ClassVar[str]

    @abc.abstractmethod
    def scenario_value_and_grad(self, problem: TuneProblem):
        """``(theta, batch) -> (losses (B,), gradients)``, unjitted: every scenario's loss
        (``problem.losses_fn()``) and its gradient with respect to ``theta`` (each leaf with
        the batch axis in front, ``(B, ...)``); the tuner aggregates both over the whole batch
        (:func:`_compiled`)."""

    def resolve(self, problem: TuneProblem, n_stacked: int = 1) -> AbstractGradient:
        return self


class ForwardGradient(AbstractGradient):
    """Forward mode, one tangent per scalar parameter (:func:`forward_value_and_grad`)."""

    name: ClassVar[str] = "forward"

    def scenario_value_and_grad(self, problem):
        losses = problem.losses_fn()

        def vg(theta, batch):
            val, jac, unravel = _tangents(lambda th: losses(th, batch), theta)
            return val, jax.vmap(unravel)(jac.T)  # (P, B) tangents -> a gradient a scenario

        return vg


class ReverseGradient(AbstractGradient):
    """Reverse mode through the loop's ``adjoint`` (:class:`DiscreteAdjoint` by default:
    memory ~ sqrt(steps))."""

    adjoint: AbstractAdjoint = eqx.field(default_factory=DiscreteAdjoint)
    name: ClassVar[str] = "reverse"

    def scenario_value_and_grad(self, problem):
        if problem.flies:
            raise ValueError(
                "ReverseGradient: a free base's loop has no adjoint here; differentiate it in "
                "forward mode (ForwardGradient or AutoGradient)"
            )
        losses = problem.losses_fn(self.adjoint, per_lane=True)

        def vg(theta, batch):
            b = jax.tree_util.tree_leaves(batch)[0].shape[0]
            lanes = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (b, *x.shape)), theta)
            L, pullback = jax.vjp(lambda t: losses(t, batch), lanes)
            (J,) = pullback(jnp.ones_like(L))  # scenario i's loss depends on lane i alone
            return L, J

        return vg


class AutoGradient(AbstractGradient):
    """Forward mode for few scalar parameters, else reverse mode, by the measured crossovers
    above and the number of scenarios evaluated together (the training set times the node
    counts batched)."""

    name: ClassVar[str] = "auto"

    def resolve(self, problem, n_stacked=1):
        if problem.flies:  # no adjoint of the free loop: forward mode whatever the count
            return ForwardGradient()
        n = sum(int(np.size(v)) for v in problem.theta0.values())
        b = n_stacked * int(jax.tree_util.tree_leaves(problem.batches["train"])[0].shape[0])
        limit = FORWARD_MAX_PARAMS["small" if b <= SMALL_BATCH else "large"]
        return ForwardGradient() if n <= limit else ReverseGradient()

    def scenario_value_and_grad(self, problem):
        return self.resolve(problem).scenario_value_and_grad(problem)


#: ``tune.gradient``'s names for the strategies.
GRADIENT_MODES = {"auto": AutoGradient, "forward": ForwardGradient, "reverse": ReverseGradient}


def gradient_mode(problem: TuneProblem, n_stacked: int = 1) -> str:
    """'forward' or 'reverse': how the problem's gradient is taken when ``n_stacked``
    problems like it run as one batch."""
    return problem.gradient.resolve(problem, n_stacked).name


def _stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


# --------------------------------------------------------------------------- the methods
class Stack(NamedTuple):
    """K problems of one structure as one batch, what a method works on: their compiled
    programs (``loss``, ``value_and_grad``, ``population``: each over a leading K axis), their
    starting parameters stacked (``theta0``, and ravelled: ``flat0`` (K, P)), and the ravel
    helpers between a problem's ``theta`` dict and its flat vector."""

    K: int
    loss: Any
    value_and_grad: Any
    population: Any
    theta0: Any
    flat0: Any
    unravel: Any
    ravel_k: Any
    unravel_k: Any


class AbstractMethod(eqx.Module):
    """An optimiser over K stacked problems, in optax's shape: :meth:`init` gives its state
    (with what it compiles once, ``aux``), :meth:`step` one step (or generation) from a state to
    the next; :meth:`save` and :meth:`load` put a state in a checkpoint's arrays and back."""

    uses_gradient: ClassVar[bool] = False

    @abc.abstractmethod
    def init(self, stack: Stack) -> tuple[Any, Any]:
        """``(aux, state)``: helpers built once, and the state at the start."""

    @abc.abstractmethod
    def step(self, aux, state, stack: Stack, train):
        """``(state, train_loss (K,), grad_norm (K,), candidate theta)`` after one step on the
        stacked training sets ``train``; the candidate is what the validation set judges."""

    @abc.abstractmethod
    def save(self, state, stack: Stack) -> dict[str, np.ndarray]:
        """The state as named arrays (``flat``: the current parameters, (K, P))."""

    @abc.abstractmethod
    def load(self, aux, template, arrays: dict, stack: Stack):
        """The state :meth:`save` wrote, in the structure of ``template`` (an initial state)."""


class GradientMethod(AbstractMethod):
    """Any optax optimiser on the loss's gradient (the problem's :class:`AbstractGradient`);
    ``optimizer`` an ``optax.GradientTransformation``."""

    optimizer: Any = eqx.field(static=True)
    uses_gradient: ClassVar[bool] = True

    def init(self, stack):
        opt = self.optimizer
        opt_state = jax.vmap(opt.init)(stack.theta0)
        update = (
            jax.vmap(opt.update) if stack.K > 1 else _lift(opt.update, (0, 0, 0), 1, opt.update)
        )
        return update, (stack.theta0, opt_state)

    def step(self, update, state, stack, train):
        theta, opt_state = state
        loss, g = stack.value_and_grad(theta, train)
        sq = [jnp.sum(x**2, axis=tuple(range(1, x.ndim))) for x in jax.tree_util.tree_leaves(g)]
        gnorm = np.asarray(jnp.sqrt(sum(sq)), float)
        updates, opt_state = update(g, opt_state, theta)
        theta = jax.tree_util.tree_map(lambda a, b: a + b, theta, updates)
        return (theta, opt_state), loss, gnorm, theta

    def save(self, state, stack):
        theta, opt_state = state
        arrays = {
            f"s{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(opt_state))
        }
        arrays["flat"] = np.asarray(stack.ravel_k(theta))
        return arrays

    def load(self, aux, template, arrays, stack):
        leaves, treedef = jax.tree_util.tree_flatten(template[1])
        opt_state = jax.tree_util.tree_unflatten(
            treedef, [jnp.asarray(arrays[f"s{i}"]) for i in range(len(leaves))]
        )
        return stack.unravel_k(jnp.asarray(arrays["flat"])), opt_state


class CMAESMethod(AbstractMethod):
    """evosax's CMA-ES: ``population`` candidates a generation, evaluated as one batch, from a
    step ``sigma`` in the unconstrained parameters; ``seed`` one random stream for all K problems
    (each as if tuned alone). Needs evosax (``pip install 'ara-jax[es]'``)."""

    population: int = eqx.field(static=True, default=16)
    sigma: float = eqx.field(static=True, default=0.3)
    seed: int = eqx.field(static=True, default=0)

    def init(self, stack):
        from evosax.algorithms import CMA_ES

        es = CMA_ES(population_size=self.population, solution=stack.flat0[0])
        es_params = es.default_params.replace(std_init=self.sigma)
        key = jax.random.key(self.seed)
        key, k0 = jax.random.split(key)
        es_state = jax.vmap(es.init, in_axes=(None, 0, None))(k0, stack.flat0, es_params)
        ask = _lift(es.ask, (None, 0, None), stack.K)
        tell = _lift(es.tell, (None, 0, 0, 0, None), stack.K)
        return (es_params, ask, tell, jax.vmap(stack.unravel_k)), (es_state, key)

    def step(self, aux, state, stack, train):
        es_params, ask, tell, unravel_pop = aux
        es_state, key = state
        key, ka, kt = jax.random.split(key, 3)
        pop, es_state = ask(ka, es_state, es_params)
        fit = stack.population(unravel_pop(pop), train)  # (K, population)
        es_state, _ = tell(kt, pop, fit, es_state, es_params)
        loss = jnp.min(fit, axis=1)
        return (es_state, key), loss, np.full(stack.K, np.nan), stack.unravel_k(es_state.mean)

    def save(self, state, stack):
        es_state, key = state
        arrays = {f"s{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(es_state))}
        arrays["flat"] = np.asarray(es_state.mean)
        arrays["key"] = np.asarray(jax.random.key_data(key))
        return arrays

    def load(self, aux, template, arrays, stack):
        leaves, treedef = jax.tree_util.tree_flatten(template[0])
        es_state = jax.tree_util.tree_unflatten(
            treedef, [jnp.asarray(arrays[f"s{i}"]) for i in range(len(leaves))]
        )
        return es_state, jax.random.wrap_key_data(jnp.asarray(arrays["key"]))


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
    loss_j, vg_j, pop_j = _compiled(first, stacked=K, programs=programs)
    train = _stack([p.batches["train"] for p in problems])
    val = _stack([p.batches["validate"] for p in problems])
    theta0s = [{k: jnp.asarray(v, first.dtype) for k, v in p.theta0.items()} for p in problems]
    theta0 = _stack(theta0s)
    unravel = ravel_pytree(theta0s[0])[1]
    ravel_k = jax.vmap(lambda t: ravel_pytree(t)[0])
    unravel_k = jax.vmap(unravel)
    flat0 = ravel_k(theta0)  # (K, P)
    stack = Stack(K, loss_j, vg_j, pop_j, theta0, flat0, unravel, ravel_k, unravel_k)
    ckpt_path = out / f"checkpoint{tag}.npz" if out is not None else None
    if out is not None:
        mark_out_dir(out)
    h = "".join(p.fingerprint for p in problems)
    timing: dict[str, Any] = {"problems_batched": K}

    def clock(fn):
        """(first call, second call) wall times: compile plus run, then run."""
        out = []
        for _ in range(2):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(theta0, train))
            out.append(time.perf_counter() - t0)
        return out

    progress(f"compiling the loss ({first.settings.n_steps} steps a scenario) ...")
    timing["compile_forward_s"], timing["forward_s"] = clock(loss_j)
    aux, mstate = method.init(stack)
    if method.uses_gradient:
        mode = gradient_mode(first, K)
        progress(f"compiling its gradient ({mode} mode) ...")
        timing["compile_gradient_s"], timing["gradient_s"] = clock(vg_j)
        timing["gradient_over_forward"] = timing["gradient_s"] / timing["forward_s"]
        timing["gradient_mode"] = mode
        timing["n_params"] = int(flat0.shape[1])

    ts = TrainState.start(flat0)
    if resume and ckpt_path is not None and ckpt_path.exists():
        ts, arrays = _restore(ckpt_path, h)
        mstate = method.load(aux, mstate, arrays, stack)
        progress(f"resumed from step {ts.step}")
    elif resume:
        which = f"checkpoint{tag}.npz"
        progress(f"no {which} in {out}: starting from step 1")

    def save(ts: TrainState, mstate) -> None:
        arrays = method.save(mstate, stack)
        arrays["best_flat"] = ts.best_flat
        write_npz(ckpt_path, arrays, ts.meta(h))

    last = [hist[-1]["wall_s"] for hist in ts.histories if hist]
    t_start = time.perf_counter() - (max(last) if last else 0.0)
    done, saved = (ts, mstate), ts.step  # the last finished step; the one on disk

    def keeper() -> str | None:
        nonlocal saved
        ts_d, mstate_d = done
        if ckpt_path is None or ts_d.step <= saved:
            return None
        save(ts_d, mstate_d)
        saved = ts_d.step
        return (
            f"interrupted after step {ts_d.step}: checkpoint {ckpt_path.name} written; "
            f"--resume continues from step {ts_d.step + 1}"
        )

    if keep is not None:
        keep(keeper)
    try:
        for step in range(ts.step, run.steps):
            if not ts.active.any():
                break
            t_step, cpu_step = time.perf_counter(), time.process_time()
            mstate, loss, gnorm, cand = method.step(aux, mstate, stack, train)
            loss = np.asarray(loss, float)
            vloss = np.asarray(loss_j(cand, val), float)
            now = time.perf_counter()
            wall, step_s, cpu_s = now - t_start, now - t_step, time.process_time() - cpu_step
            flat = np.asarray(ravel_k(cand))
            ts, stopped = ts.record(
                step + 1, loss, vloss, flat, gnorm, wall, run.patience, step_s, cpu_s
            )
            took = f"  {step_s:.2f} s"
            if K == 1:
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
            for k in stopped:
                progress(
                    f"{labels[k] + ': ' if labels[k] else ''}early stop: validation loss did "
                    f"not improve for {run.patience} steps"
                )
            ts = ts.stop(stopped)
            done = (ts, mstate)  # one assignment: an interrupt sees this step whole or not at all
            if ckpt_path is not None and (
                (step + 1) % run.checkpoint_every == 0 or stopped or step + 1 == run.steps
            ):
                save(ts, mstate)
                saved = ts.step
            if on_step is not None:
                on_step(step + 1)
    except BaseException:
        # Ctrl-C, or an exception from on_step: the steps finished since the last checkpoint are
        # in memory; write them, then let the exception go on.
        line = keeper()
        if line:
            progress(line)
        raise
    finally:
        if keep is not None:
            keep(None)
    ts = done[0]
    results = [
        (
            {k: np.asarray(v) for k, v in unravel(jnp.asarray(ts.best_flat[i])).items()},
            ts.histories[i],
            float(ts.best_val[i]),
        )
        for i in range(K)
    ]
    return results, timing
