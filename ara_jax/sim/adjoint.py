"""A custom adjoint for the fixed-step loop: the discrete adjoint with two-level checkpointing.

``carry_{n+1} = step(n, carry_n, params)`` for ``n = 0 .. N-1``. Reverse mode through JAX's own
transpose of this loop stores every step's residuals (hundreds of small per-step arrays for the
closed loop: 608 MiB for the tuner's 16 scenarios of 3 s) and ran at 18x the forward pass on two
CPU cores; this adjoint at 11x, with 1.3 MiB (docs/tuning.md). Here the forward pass keeps only
the carry at the start of each block of ``B`` steps; the backward pass walks the blocks in
reverse, recomputes the block's carries (``B`` of them), and then walks its steps in reverse,
pulling the cotangent back through one step at a time with ``jax.vjp`` of that step alone::

    lambda_n = (d step / d carry_n)^T lambda_{n+1},   g += (d step / d params)^T lambda_{n+1}

It is the same gradient as differentiating the loop (exactly the same arithmetic, only reordered),
with about ``N / B + B`` carries in memory instead of every step's residuals: ``B ~ sqrt(N)``
gives ``2 sqrt(N)`` carries (for 3 s at dt = 2e-4, 245 carries of one trajectory's ~80 scalars).

Reverse mode only: forward mode (``jax.jvp``) is not defined through it; the tuner uses the plain
loop for forward mode.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["fixed_step_loop", "block_length"]


def block_length(n_steps: int) -> int:
    """The checkpoint block: ``ceil(sqrt(n_steps))`` steps (memory ~ 2 sqrt(n_steps) carries)."""
    return max(1, math.isqrt(max(n_steps - 1, 0)) + 1)


def _run(step, carry, params, n0, length):
    return jax.lax.fori_loop(0, length, lambda i, c: step(n0 + i, c, params), carry)


def _forward(step, carry0, params, n_steps, block):
    """The loop, and the carries at the start of each full block (stacked) and of the tail."""
    n_full, tail = divmod(n_steps, block)

    def body(c, k):
        return _run(step, c, params, k * block, block), c

    c, starts = jax.lax.scan(body, carry0, jnp.arange(n_full))
    c_tail = c
    c = _run(step, c, params, n_full * block, tail)
    return c, (starts, c_tail)


def _float0(x):
    """The (zero) cotangent of a non-differentiable leaf: flags, step counters."""
    return np.zeros(np.shape(x), dtype=jax.dtypes.float0)


def _vjp_step(step, n, c, params, lam, g):
    """Pull ``(lam, g)`` back through step ``n`` taken from carry ``c``."""
    c_d, c_n = eqx.partition(c, eqx.is_inexact_array)
    p_d, p_n = eqx.partition(params, eqx.is_inexact_array)

    def f(c_d, p_d):
        out = step(n, eqx.combine(c_d, c_n), eqx.combine(p_d, p_n))
        return eqx.filter(out, eqx.is_inexact_array)

    _, pull = jax.vjp(f, c_d, p_d)
    lam, dp = pull(lam)
    return lam, jax.tree_util.tree_map(jnp.add, g, dp)


def _block_backward(step, c_start, params, n0, length, lam, g):
    """Pull ``(lam, g)`` back through the ``length`` steps starting at step ``n0``: recompute
    the block's carries from its start, then walk them in reverse."""
    if length == 0:
        return lam, g

    def record(c, i):
        return step(n0 + i, c, params), c

    _, states = jax.lax.scan(record, c_start, jnp.arange(length))

    def back(acc, xs):
        c, i = xs
        return _vjp_step(step, n0 + i, c, params, *acc), None

    (lam, g), _ = jax.lax.scan(back, (lam, g), (states, jnp.arange(length)), reverse=True)
    return lam, g


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 3, 4))
def fixed_step_loop(step, carry0, params, n_steps: int, block: int):
    """``step`` applied ``n_steps`` times: ``carry = step(n, carry, params)``; the final carry.

    ``step`` must be pure and close over no traced values (pass them in ``params``); ``n`` is an
    int32 scalar. Reverse-mode gradients flow to the inexact leaves of ``carry0`` and ``params``
    through the custom adjoint described in the module docstring; ``block`` sets its checkpoint
    spacing (:func:`block_length`).
    """
    return _forward(step, carry0, params, n_steps, block)[0]


def _fwd(step, carry0, params, n_steps, block):
    cT, (starts, c_tail) = _forward(step, carry0, params, n_steps, block)
    return cT, (starts, c_tail, params)


def _bwd(step, n_steps, block, res, ct):
    starts, c_tail, params = res
    n_full, tail = divmod(n_steps, block)
    lam = eqx.filter(ct, eqx.is_inexact_array)  # drops the float0 cotangents of flags
    g = jax.tree_util.tree_map(jnp.zeros_like, eqx.filter(params, eqx.is_inexact_array))
    lam, g = _block_backward(step, c_tail, params, n_full * block, tail, lam, g)

    def body(acc, xs):
        c_start, k = xs
        return _block_backward(step, c_start, params, k * block, block, *acc), None

    (lam, g), _ = jax.lax.scan(body, (lam, g), (starts, jnp.arange(n_full)), reverse=True)

    def fill(template, got):
        leaves_t, treedef = jax.tree_util.tree_flatten(template)
        got_leaves = jax.tree_util.tree_leaves(got)
        it = iter(got_leaves)
        out = [next(it) if eqx.is_inexact_array(x) else _float0(x) for x in leaves_t]
        return jax.tree_util.tree_unflatten(treedef, out)

    return fill(c_tail, lam), fill(params, g)  # c_tail: any carry serves as the template


fixed_step_loop.defvjp(_fwd, _bwd)
