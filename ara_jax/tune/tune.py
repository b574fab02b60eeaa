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

# The modules' private helpers: the tests' and the experiments' way in.
from .gradients import FORWARD_MAX_PARAMS as FORWARD_MAX_PARAMS
from .gradients import (  # noqa: F401 (the face: every name of the module)
    GRADIENT_MODES,
    AbstractGradient,
    AutoGradient,
    ForwardGradient,
    ReverseGradient,
    forward_value_and_grad,
    gradient_mode,
)
from .gradients import SMALL_BATCH as SMALL_BATCH
from .gradients import _tangents as _tangents
from .loop import (  # noqa: F401 (the face: every name of the module)
    RunSpec,
    TrainState,
    optimise,
)
from .loop import _restore as _restore
from .methods import (  # noqa: F401 (the face: every name of the module)
    AbstractMethod,
    CMAESMethod,
    GradientMethod,
    Stack,
)
from .methods import _stack as _stack
from .pieces import (  # noqa: F401 (the face: every name of the module)
    Programs,
    split,
)
from .pieces import _compiled as _compiled
from .pieces import _lift as _lift
from .pieces import _piece as _piece
from .pieces import _piecewise as _piecewise
from .problem import (  # noqa: F401 (the face: every name of the module)
    AGGREGATES,
    LOSS_WEIGHTINGS,
    MIN_LANES,
    MIN_LANES_GRADIENT,
    PIECES,
    LossSpec,
    Scored,
    TuneProblem,
    aggregate,
    free_loss,
    free_parts,
    regret,
)
from .problem import _combined as _combined

#: Every module's names (problem, gradients, pieces, methods, loop, in that order).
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
    "forward_value_and_grad",
    "gradient_mode",
    "AbstractGradient",
    "AutoGradient",
    "ForwardGradient",
    "ReverseGradient",
    "GRADIENT_MODES",
    "split",
    "Programs",
    "Stack",
    "AbstractMethod",
    "GradientMethod",
    "CMAESMethod",
    "RunSpec",
    "TrainState",
    "optimise",
]
