"""Every evaluation of a batch in pieces on the host's threads, aggregated over the whole
batch after (:func:`split`, :class:`Programs`): the results depend on the cut, never on the
number of threads."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..batch.run import cpu_threads, on_threads
from .problem import MIN_LANES, TuneProblem, aggregate

__all__ = [
    "split",
    "Programs",
]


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
        calls = [lambda a=a: jax.block_until_ready(fn(*a)) for a in args]
        return on_threads(calls, self.threads, "ara-jax-tune")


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
    ``(K, P, ...)`` parameters to ``(K, P)`` losses. The population loss's ``cut_as = n``
    cuts the batch into the pieces a batch of ``n`` scenarios is cut into (the last padded):
    another set of scenarios evaluated by the program the training set's pieces compiled.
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

    def run(prog, theta, batch, out_ax, min_lanes=cut[1], cut_as=None):
        batch = jax.tree_util.tree_map(np.asarray, batch)
        n = jax.tree_util.tree_leaves(batch)[0].shape[ax]
        lead = jax.tree_util.tree_leaves(theta)[0].shape[:out_ax]  # K and P where they are
        # Pieces of the size a batch of cut_as scenarios (default: this one) is cut into.
        per = split(cut_as or n, cut[0], int(np.prod(lead, dtype=int)), min_lanes)[0]
        m = -(-n // per)
        outs = programs.map(prog, [(theta, _piece(batch, ax, i * per, per, n)) for i in range(m)])
        cat = lambda *x: np.concatenate([np.asarray(a) for a in x], axis=out_ax)  # noqa: E731
        whole = jax.tree_util.tree_map(cat, *outs)
        return jax.tree_util.tree_map(lambda x: np.take(x, np.arange(n), axis=out_ax), whole)

    def loss(theta, batch):
        return jit["agg"](run(jit["losses"], theta, batch, ax))

    def value_and_grad(theta, batch):
        return jit["agg_vg"](*run(jit["scenario_vg"], theta, batch, ax, cut[2]))

    def population(thetas, batch, cut_as=None):
        return jit["agg_population"](run(jit["population"], thetas, batch, ax + 1, cut_as=cut_as))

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
            a if ax is None else jax.tree_util.tree_map(lambda x: _host(x)[0], a)
            for a, ax in zip(args, in_axes)
        ]
        return jax.tree_util.tree_map(lambda x: _host(x)[None], jf(*args))

    return one


def _host(x):
    """``x`` as a NumPy array where that is the same argument to a program (on the CPU, neither
    weakly typed nor a PRNG key), so that taking and giving back the problems' axis is
    NumPy's indexing, not one small program for XLA to compile per shape (36 of them on a
    tuning run's first steps); ``x`` itself otherwise (a tracer among them: under a trace the
    indexing is one more operation of the traced program)."""
    if isinstance(x, np.ndarray):
        return x
    if (
        isinstance(x, jax.Array)
        and not isinstance(x, jax.core.Tracer)
        and not x.weak_type
        and not jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
        and all(d.platform == "cpu" for d in x.devices())
    ):
        return np.asarray(x)
    return x
