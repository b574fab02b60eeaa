"""The tuner's problem: the loss of one set of gains over batched scenario sets.

:class:`TuneProblem` maps the unconstrained parameters ``theta`` to each scenario's loss
(:meth:`~TuneProblem.losses_fn`), which :func:`aggregate` makes one number: the mean, the worst
case, the CVaR, or the no-regret objective against a baseline (:func:`regret`, on a
:class:`Scored` batch). A free base's scenario loss is the end effector's (:func:`free_loss`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..sim.adjoints import AbstractAdjoint, simulate_batch
from ..sim.free_flight import free_outcome
from ..sim.free_metrics import ee_error
from ..sim.loops import AbstractLoop, loop_of
from ..sim.params import ScenarioParams
from ..sim.simulate import SimSettings
from .gradients import AbstractGradient, AutoGradient
from .params import AbstractParam, apply_params

__all__ = [
    "LossSpec",
    "Scored",
    "TuneProblem",
    "free_loss",
    "free_parts",
    "regret",
    "aggregate",
    "AGGREGATES",
    "LOSS_WEIGHTINGS",
    "PIECES",
    "MIN_LANES",
    "MIN_LANES_GRADIENT",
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

    def _per_scenario(self, adjoint, per_lane: bool, of_metrics, of_free):
        """``(theta, batch) -> (B, ...)``: ``of_metrics`` of each scenario's loop metrics (a
        prescribed base, the batch run by :func:`simulate_batch` with ``adjoint``) or
        ``of_free`` of each built scenario (a free base); ``per_lane`` as for
        :meth:`losses_fn`."""
        settings, dtype, params, loop = self.settings, self.dtype, self.params, self.loop
        axes = (0 if per_lane else None, 0)

        def through_metrics(theta, batch):
            one = lambda th, t: loop.build(apply_params(params, th, t), dtype)  # noqa: E731
            scenarios = jax.vmap(one, in_axes=axes)(theta, batch)
            return jax.vmap(of_metrics)(simulate_batch(scenarios, settings, adjoint))

        def through_samples(theta, batch):
            one = lambda th, t: of_free(loop.build(apply_params(params, th, t), dtype))  # noqa: E731
            return jax.vmap(one, in_axes=axes)(theta, batch)

        # The loss reads what its loop declares it gives (AbstractLoop.loss_reads_samples): the
        # metrics the loop accumulates at every step, through the batched loop and its adjoint,
        # or its saved samples, a scenario at a time.
        return through_samples if loop.loss_reads_samples else through_metrics

    def parts_fn(self, adjoint: AbstractAdjoint | None = None, per_lane: bool = False):
        """``parts(theta, scenarios) -> (B, J)``: each scenario's loss split into its parts
        (pure, jittable): on a prescribed base a joint each (the joint's tracking and torque
        terms, a divergence's penalty shared equally), on a free base the end effector's
        (:func:`free_loss`) and each joint's tracking term (:func:`free_parts`).
        ``scenarios``: a batched tree (never :class:`Scored`). ``adjoint`` and ``per_lane`` as
        for :meth:`losses_fn`."""
        spec, settings = self.loss, self.settings
        T = settings.t_final

        def of_metrics(m):
            track = m.te2_integral if spec.weighting == "time" else m.e2_settled_integral
            share = spec._replace(divergence_penalty=spec.divergence_penalty / track.shape[0])
            tau2, tv = m.rms_torque**2 * T, m.torque_variation * T
            return _combined(share, T, track, tau2, tv, m.diverged, m.t_diverged)

        return self._per_scenario(
            adjoint, per_lane, of_metrics, lambda sc: free_parts(sc, settings, spec)
        )

    def losses_fn(self, adjoint: AbstractAdjoint | None = None, per_lane: bool = False):
        """``losses(theta, batch) -> (B,)``: each scenario's loss (pure, jittable): the sum of
        its terms (the joints' summed, as :meth:`parts_fn` splits them), or with
        ``aggregate = "regret"`` its :func:`regret` against the baseline that the batch carries
        (a :class:`Scored` batch).

        ``adjoint``: how reverse mode differentiates the loop (:func:`simulate_batch`).
        ``per_lane``: ``theta``'s leaves carry the batch axis too (``(B, ...)``, scenario ``i``
        built with ``theta[i]``): reverse mode through it gives every scenario's own gradient
        in one backward pass (the vjp of ones).
        """
        spec, settings = self.loss, self.settings
        if spec.aggregate == "regret":
            parts, w = self.parts_fn(adjoint, per_lane), spec.regret_weight
            return lambda theta, b: regret(parts(theta, b.scenarios), b.baseline, w)
        T = settings.t_final

        def of_metrics(m):
            if spec.weighting == "time":
                track = jnp.sum(m.te2_integral)
            else:
                track = jnp.sum(m.e2_settled_integral)
            tau2 = jnp.sum(m.rms_torque**2) * T
            tv = jnp.sum(m.torque_variation) * T
            return _combined(spec, T, track, tau2, tv, m.diverged, m.t_diverged)

        return self._per_scenario(
            adjoint, per_lane, of_metrics, lambda sc: free_loss(sc, settings, spec)
        )

    @property
    def loop(self) -> AbstractLoop:
        """The loop that runs the scenarios (:func:`~ara_jax.sim.loops.loop_of`): a free
        base's loss is the end effector's error (:func:`free_loss`)."""
        train = self.batches["train"]
        return loop_of(train.scenarios if isinstance(train, Scored) else train)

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
    (:func:`~ara_jax.sim.free_metrics.ee_error`, m^2 s) summed over the samples from the settle
    time (or weighted by time from 0: ITSE), the torque terms the arm's ``int |tau|^2 dt`` and
    its total variation over the samples; a diverged run (a non-finite state, past
    ``sim.tilt_bound`` or ``sim.position_bound``) costs the penalty ``(1 + (T - t_div) / T)``
    plus its tracking term, as on a prescribed base."""
    return _free_loss(sc, settings, spec, *free_outcome(sc, settings))


def _weighted(tr, e2, settings: SimSettings, spec: LossSpec):
    """The tracking integral of squared errors ``e2`` (T, ...) over the saved samples: from
    the settle time, or weighted by time (ITSE)."""
    h = settings.save_dt
    t = tr.t.reshape(tr.t.shape + (1,) * (e2.ndim - 1))
    if spec.weighting == "time":
        return jnp.sum(t * e2, axis=0) * h
    return jnp.sum(jnp.where(t >= settings.settle_time - 1e-9, e2, 0.0), axis=0) * h


def _free_loss(sc, settings: SimSettings, spec: LossSpec, m, tr):
    h = settings.save_dt
    track = _weighted(tr, ee_error(tr, sc) ** 2, settings, spec)
    tau2 = jnp.sum(tr.tau**2) * h
    tv = jnp.sum(jnp.abs(jnp.diff(tr.tau, axis=0)))
    return _combined(spec, settings.t_final, track, tau2, tv, m["diverged"] > 0, m["t_diverged"])


def free_parts(sc, settings: SimSettings, spec: LossSpec):
    """A free-base scenario's loss in parts (1 + n,): the end effector's (:func:`free_loss`,
    with the torque terms and a divergence's penalty) and each joint's tracking term
    ``int (q_d - q)^2 dt`` over the same samples (rad^2 s), so that the regret objective holds
    every joint no worse than the baseline as well as the end effector."""
    m, tr = free_outcome(sc, settings)
    qd = jax.vmap(lambda t: sc.reference(t).qd)(tr.t)
    joints = jnp.nan_to_num(_weighted(tr, (qd - tr.state.q) ** 2, settings, spec))
    return jnp.concatenate([_free_loss(sc, settings, spec, m, tr)[None], joints])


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
