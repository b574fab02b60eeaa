"""Keep XLA from recomputing shared intermediates in every consumer.

XLA's fusion pass duplicates cheap elementwise producers (sin, cos, sign, ...) into each consumer
fusion. The closed loop's state has ~80 outputs per step, so shared terms such as the reference,
the sliding variable and the torque were recomputed dozens of times: the vmapped loop ran at
0.6e6 trajectory-steps/s instead of 8e6 (2 cores, measured). Dividing by a runtime one (XLA does
not fold ``exp(t * 0)``, as ``t * 0`` is not 0 for infinite t) makes each value an expensive op,
which XLA computes once and shares. ``jax.lax.optimization_barrier`` did not change the fusion on
CPU (measured). The division is exact: ``x / 1.0 == x``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["materialize"]


def materialize(tree, t):
    """``tree`` unchanged in value, computed once by XLA. ``t``: any unbatched traced scalar."""
    one = jnp.exp(t * 0.0)
    return jax.tree_util.tree_map(lambda v: v / one, tree)
