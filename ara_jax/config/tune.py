"""``[tune]``: what to tune, how, and on which scenario sets.

::

    [tune]
    method = "gradient"            # or "cmaes" (evosax, the population as one batch)
    params = ["controller.rbf.width", "controller.rbf.centre_scale",
              "controller.rbf.gamma_M", "controller.rbf.gamma_C", "controller.rbf.gamma_G"]
    optimizer = "adam"             # any optax optimizer taking learning_rate
    learning_rate = 0.05
    schedule = "constant"          # constant | cosine | exponential
    steps = 30
    clip_norm = 0.0                # 0: no clipping
    train_sign = "tanh"            # the smooth sign while training
    train_sign_width = 0.05
    t_final = 3.0                  # training horizon (evaluation uses sim.t_final)
    loss_from = 2.0                # s: the tracking term integrates |e|^2 from here (default
                                   # sim.settle_time, capped at half the training horizon)
    loss_weighting = "uniform"     # or "time": int t |e|^2 dt from 0 (ITSE)
    weight_torque = 1e-8           # loss = tracking + w_tau int |tau|^2 + w_tv TV(tau)
    weight_variation = 1e-9
    divergence_penalty = 1.0       # a diverged scenario: penalty (1 + (T - t_div) / T) plus its
                                   # tracking term up to its last good state
    aggregate = "mean"             # over the scenarios: mean, max, cvar or regret
    cvar_alpha = 0.25              # cvar: the mean of the worst alpha fraction
    regret_weight = 10.0           # regret: each joint's loss over the baseline's, r, as
                                   # mean r + regret_weight mean max(0, r - 1)
    baseline = "old/tuned.json"    # the gains compared with (default: the config's own)
    checkpoint_every = 10
    patience = 0                   # early stopping on the validation loss (0: off)
    seed = 0
    centres = "free"               # or "ordered" (increasing along the nodes, per input)
    population = 16                # CMA-ES
    sigma = 0.3                    # CMA-ES initial step in the unconstrained parameters
    gradient = "auto"              # forward mode for few parameters, else reverse (adjoint)
    pieces = 8                     # each batch cut into this many pieces, run on the host's
                                   # threads at once (--threads); results depend on it, not on
                                   # the threads

    [tune.train]                   # two scenario sets in the sweep's syntax, disjoint
    mode = "random"
    samples = 16
    seed = 1
    [tune.train.axes]
    "plant.payload_mass" = { start = 0.0, stop = 2.0 }

    [tune.validate]
    ...

    [tune.holdout]                 # optional: a large held-out set, evaluated before and after
    ...                            # (median, 95th percentile, worst, divergences)

    [tune.envelope]                # where the gains are claimed for (default: the training
    num = 5                        # ranges): after tuning, tuned against baseline on this grid,
    [tune.envelope.axes]           # ends included, into tuned.json's envelope block
    "plant.payload_mass" = { start = 0.0, stop = 2.6, num = 7 }

    [tune.structure]
    nodes = [3, 5, 7, 9, 11]       # tune each node count (a mask over the maximum)
    batched = true                 # all counts as one batch (false: one after another)
"""

from __future__ import annotations

from .tune_problem import (  # noqa: F401 (the face: every name of the module)
    TuneSetup,
    baseline_losses,
    baseline_raw,
    check_tune,
    config_values,
    make_problem,
    method_of,
    scenario_set,
    tuned_params,
    tuned_raw,
    with_nodes,
)
from .tune_problem import _keys_of as _keys_of
from .tune_problem import _optimizer as _optimizer
from .tune_spec import _TUNABLE as _TUNABLE
from .tune_spec import (  # noqa: F401
    ENVELOPE_MAX,
    ENVELOPE_NUM,
    PARAM_KEYS,
    PROBE_PARAMS,
    TUNE_KEYS,
    TuneSpec,
    envelope_of,
    parse_envelope,
    parse_tune,
    tune_hash,
)

#: The two modules' names: the spec's, then the problem's.
__all__ = [
    "TuneSpec",
    "parse_tune",
    "parse_envelope",
    "envelope_of",
    "tune_hash",
    "ENVELOPE_NUM",
    "ENVELOPE_MAX",
    "TUNE_KEYS",
    "PARAM_KEYS",
    "PROBE_PARAMS",
    "TuneSetup",
    "check_tune",
    "make_problem",
    "tuned_params",
    "method_of",
    "config_values",
    "tuned_raw",
    "with_nodes",
    "baseline_raw",
    "baseline_losses",
    "scenario_set",
]
