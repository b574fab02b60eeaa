"""Where the free-flying robot's step spends its time: the loop of benchmarks/free_flight.py with
its parts taken away one at a time.

    python benchmarks/free_flight_stages.py [--batch 256] [--steps 2000] [--repeat 3] [--kernels]
                                            [--sweep] [--dtype float32]

The same robot, dt and manifold RK4 step as benchmarks/free_flight.py, float64 (or
``--dtype``'s), ``vmap`` over B lanes, each lane its own initial shoulder angle (1e-4 rad apart),
so that no part of the step is the same in every lane (XLA computes such a part once for all).
Rows:

- the geometric flight controller with the ``full``, ``static`` and ``none`` arm compensation,
  each with the adaptive RBF arm controller, then ``full`` and ``none`` with the PD controller;
- the coupled dynamics alone: ``accelerations`` under a constant input (the controllers, the
  rotors' lag and the allocation taken out), the open loop of ``mujoco.rollout``'s rows.

Reported: trajectory-steps/s of the median run, its wall and CPU time, and the CPU time per
lane-step (the four Runge-Kutta evaluations together). The runs are interleaved.
``--sweep`` runs each row as ``ara-jax sweep`` runs a free base (its XLA options, the lanes in
groups of ``CoupledLoop.group_lanes`` mapped one after another). ``--kernels`` adds, for each
row, the loop bodies XLA compiled (``hlo_loops.py``): the kernels its CPU runtime dispatches
at each iteration and the elementwise operations inside them.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(1, str(HERE.parent))

from ara_jax.app._xla import configure_process  # noqa: E402

# as `ara-jax simulate` runs the free robot, or with --sweep as `ara-jax sweep` does
SWEEP = "--sweep" in sys.argv
configure_process(os.environ, free_base=True, sweep=SWEEP)

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_x64", True)

from free_flight import DT, _scenario, in_groups  # noqa: E402
from machine import cpu_model  # noqa: E402

from ara_jax.sim.loops import CoupledLoop  # noqa: E402


def program(sc, B: int, steps: int, dynamics_only: bool = False, dtype=jnp.float64):
    """A compiled run of B lanes over ``steps`` steps; returns the lanes' final joint angles.
    The closed loops are ``simulate_free`` (the step on scalars, as ``ara-jax`` runs it); the
    dynamics alone its step with the controllers, the rotors' lag and the allocation taken
    out."""
    from ara_jax.model import floating_scalar as fs
    from ara_jax.sim.free_flight import simulate_free

    def run(dq0):
        s = eqx.tree_at(lambda s: s.x0.q, sc, sc.x0.q.at[0].add(dq0))
        if not dynamics_only:
            return simulate_free(s, DT, steps, steps).state.q[-1]
        lag0 = jnp.clip(s.flight(0.0, s.x0, jnp.zeros(2, dtype)), 0.0, s.thrust_max)
        n = s.x0.q.shape[0]
        # hover thrust along body z, the arm unactuated: the open loop's constant input
        u0 = (0.0,) * 5 + (jnp.sum(lag0),) + (0.0,) * n
        sf = fs.unpack(s.robot)
        field = lambda y, z, c: (fs.accelerations(sf, y, u0), ())  # noqa: E731

        def one(x, _):
            return fs.rk4_step(field, x, (), jnp.asarray(DT, dtype))[0], None

        x = jax.lax.scan(one, fs.unpack_state(s.x0), None, length=steps)[0]
        return fs.pack_state(x, s.x0).q

    dq0 = 1e-4 * jnp.arange(B, dtype=dtype)
    lanes = in_groups(run, CoupledLoop.group_lanes) if SWEEP else jax.vmap(run)
    compiled = jax.jit(lanes).lower(dq0).compile()
    go = lambda: np.asarray(compiled(dq0))  # noqa: E731
    go.hlo = compiled.as_text  # what XLA made of it, for --kernels
    return go


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--sweep", action="store_true",
        help="the sweep's XLA options and its groups of lanes (CoupledLoop.group_lanes)",
    )  # fmt: skip
    ap.add_argument(
        "--kernels", action="store_true",
        help="also print what XLA compiled each row's loops into (kernels per iteration)",
    )  # fmt: skip
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    a = ap.parse_args(argv)
    dt = jnp.dtype(a.dtype)
    rows = {
        "geometric full + adaptive RBF": _scenario(dt, "full", "adaptive_rbf"),
        "geometric static + adaptive RBF": _scenario(dt, "static", "adaptive_rbf"),
        "geometric none + adaptive RBF": _scenario(dt, "none", "adaptive_rbf"),
        "geometric full + PD": _scenario(dt, "full", "pd"),
        "geometric none + PD": _scenario(dt, "none", "pd"),
    }
    fns = {k: program(sc, a.batch, a.steps, dtype=dt) for k, sc in rows.items()}
    fns["coupled dynamics alone (constant input)"] = program(
        rows["geometric none + PD"], a.batch, a.steps, dynamics_only=True, dtype=dt
    )
    for f in fns.values():
        f()  # compiled and run once before timing
    times = {k: [] for k in fns}
    for _ in range(a.repeat):
        for k, f in fns.items():
            w, c = time.perf_counter(), time.process_time()
            f()
            times[k].append((time.perf_counter() - w, time.process_time() - c))
    n = a.batch * a.steps
    print(f"{cpu_model()}; B = {a.batch}, {a.steps} steps of {DT} s, {a.dtype}, RK4")
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    print(f"{'path':42s} {'traj-steps/s':>12s} {'wall s':>7s} {'CPU s':>7s} {'CPU us/step':>11s}")
    for k, v in times.items():
        w = statistics.median(x[0] for x in v)
        c = statistics.median(x[1] for x in v)
        print(f"{k:42s} {n / w:12.3g} {w:7.3f} {c:7.3f} {1e6 * c / n:11.2f}")
    if a.kernels:
        from hlo_loops import loop_bodies

        # A time step is the outer body once and the stage body four times (the RK4 stages).
        for k, f in fns.items():
            print(f"\n{k}:")
            for body in loop_bodies(f.hlo()):
                print(f"  {body}")


if __name__ == "__main__":
    main()
