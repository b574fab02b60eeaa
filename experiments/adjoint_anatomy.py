"""Where the reverse-mode gradient's time goes: per-step costs of the discrete adjoint's parts.

On the tuner's training batch (experiments/tune_paper.toml: 16 scenarios, float32, the per-node
80-parameter problem), times loops of one closed-loop step of ``simulate_batch``'s discrete path
and reports microseconds per step for:

* ``step``: the plain loop (what the forward pass runs);
* ``step + record (block L)``: the loop that also stores every carry, in blocks of L steps (the
  discrete adjoint's block recompute); L = 123 (sqrt of the 15,000 steps) and L = 8;
* ``vjp, primal loop-invariant``: the cotangent pulled back through one step whose input carry
  does not change (XLA hoists the primal out of the loop: the transposed step alone);
* ``vjp, primal from stored carries``: the same, with the carries read back from a stored block
  of 8, as the adjoint does (primal recomputed inside each vjp).

XLA's CPU runtime runs a loop body's kernels one after another only when every buffer they touch
is at most 512 bytes (``ThunkExecutor::Options::execute_sequential_buffer_threshold``, not a
flag); a larger one (a stored block of carries, or an int32 index vector of the scan) switches
the body to the concurrent executor, whose overhead dominates kernels of 16 elements. Blocks of
8 carries of 16 float32 are 512 bytes.

    python experiments/adjoint_anatomy.py
"""

from __future__ import annotations

import copy
import importlib
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

from ara_jax.config.load import load_raw
from ara_jax.config.tune import make_problem, parse_tune
from ara_jax.sim.params import build

jax.config.update("jax_enable_x64", True)  # a program of its own: float64 as the command runs

# The modules (ara_jax.sim re-exports a function named ``simulate``).
A = importlib.import_module("ara_jax.sim.adjoint")
S = importlib.import_module("ara_jax.sim.simulate")
N = 15_000  # steps timed per variant (3 s at dt = 2e-4)


def setup():
    raw = load_raw(Path(__file__).with_name("tune_paper.toml"))
    raw["tune"]["method"] = "gradient"
    prob = make_problem(copy.deepcopy(raw), parse_tune(raw)).problem
    scen = jax.vmap(lambda t: build(t, prob.dtype))(prob.batches["train"])
    carry0, prepared = jax.vmap(lambda s: S._loop_start(s, prob.settings))(scen)
    y0 = carry0[0]
    step = S._make_step(prob.settings, S.FlatLayout.of(y0, scen), y0[0].dtype)
    return jax.vmap(step, in_axes=(None, 0, 0)), carry0, prepared


def per_step_us(fn, *args, steps=N):
    compiled = jax.jit(fn).lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return best / steps * 1e6


def main():
    step, carry0, p = setup()
    lam0 = eqx.filter(carry0, eqx.is_inexact_array)
    g0 = jax.tree_util.tree_map(jnp.zeros_like, eqx.filter(p, eqx.is_inexact_array))

    def plain(c, p):
        return jax.lax.fori_loop(0, N, lambda i, c: step(i, c, p), c)

    def record(block):
        def run(c, p):
            def blk(k, acc):
                def rec(c, i):
                    return step(k * block + i, c, p), c

                c, states = jax.lax.scan(rec, acc[0], jnp.arange(block))
                return c, jax.tree_util.tree_map(lambda a, s: a + s[-1], acc[1], states)

            return jax.lax.fori_loop(0, N // block, blk, (c, c))

        return run

    def vjp_invariant(p, lam, g):
        return jax.lax.fori_loop(0, N, lambda i, a: A._vjp_step(step, i, carry0, p, *a), (lam, g))

    _, stored = jax.lax.scan(lambda c, i: (step(i, c, p), c), carry0, jnp.arange(8))

    def vjp_stored(p, lam, g, stored):
        def blk(k, acc):
            def back(acc, xs):
                c, i = xs
                return A._vjp_step(step, k * 8 + i, c, p, *acc), None

            return jax.lax.scan(back, acc, (stored, jnp.arange(8)), reverse=True)[0]

        return jax.lax.fori_loop(0, N // 8, blk, (lam, g))

    base = per_step_us(plain, carry0, p)
    rows = [("step", base)]
    for block in (123, 8):
        rows.append((f"step + record (block {block})", per_step_us(record(block), carry0, p)))
    rows.append(("vjp, primal loop-invariant", per_step_us(vjp_invariant, p, lam0, g0)))
    rows.append(("vjp, primal from stored carries", per_step_us(vjp_stored, p, lam0, g0, stored)))
    print(f"{'part':36s} {'us/step':>8s} {'x step':>7s}")
    for name, us in rows:
        print(f"{name:36s} {us:8.2f} {us / base:7.2f}", flush=True)


if __name__ == "__main__":
    main()
