"""The paper's case 7.2 reference on the free-flying robot: does the flight controller's view of
the arm matter, and by how much (docs/free_flight.md §10)?

    python experiments/coupled_hover.py [--t-final 10] [--out out/coupled_hover]

The robot: the heavy candidate of experiments/free_flight_sizing.py (a 16 kg octocopter, rotors
1.2 m out, 55 N each, 20 ms lag, body inertia diag(3.8, 3.8, 7.3) kg m^2: eight 0.6 kg motors
at 1.2 m and a 11 kg hub), the paper's Table 2 arm 0.15 m under it with its adaptive RBF
controller (the paper's gains) following the default reference, the paper's friction with the
tanh sign (width 0.01 rad/s: the exact sign chatters under a fixed step, docs/free_flight.md
§6). A grid of payloads (0, 1, 2 kg) and winds (a steady 0, 5, 10 N along earth x plus a 3 N
gust at 0.5 Hz), each under the geometric controller with each arm compensation; RK4 at
dt = 2e-4 s, float64. Prints one row per compensation (the worst lane and the median) and
writes the per-scenario metrics as CSV.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
jax.config.update("jax_enable_x64", True)

from helpers import make  # noqa: E402

from ara_jax.control.flight import Allocation, GeometricFlight  # noqa: E402
from ara_jax.model import floating as fl  # noqa: E402
from ara_jax.sim.free_flight import (  # noqa: E402
    FreeFlightScenario,
    Wind,
    free_flyer,
    simulate_free,
)
from ara_jax.sim.free_metrics import FREE_METRIC_UNITS, free_metrics  # noqa: E402

DT = 2e-4
PAYLOADS = (0.0, 1.0, 2.0)
WINDS = (0.0, 5.0, 10.0)
GUST = 3.0


def scenario(compensation: str, lag: float = 0.02) -> FreeFlightScenario:
    _, sc, _ = make(
        {
            "plant.model": "physical",
            "plant.mount": [0.0, 0.0, -0.15],
            "controller.kind": "adaptive_rbf",
            "disturbance.sign": "tanh",
        }
    )
    body = fl.FreeBody(jnp.asarray(16.0), jnp.diag(jnp.asarray([3.8, 3.8, 7.3])), jnp.zeros(3))
    robot = free_flyer(sc.plant, body)
    ang = np.arange(8) * np.pi / 4 + np.pi / 8
    rotors = fl.Rotors(
        jnp.asarray(np.stack([1.2 * np.cos(ang), 1.2 * np.sin(ang), 0 * ang], 1)),
        jnp.asarray([1.0, -1.0] * 4),
        jnp.asarray(0.016),
    )
    mass = 16.0 + 2.0  # the body and the links; the payload is set per lane
    flight = GeometricFlight(
        kx=jnp.full(3, 4.0 * mass),
        kv=jnp.full(3, 1.4 * mass),
        kR=jnp.full(3, 1500.0),
        kW=jnp.full(3, 200.0),
        position=jnp.asarray([0.0, 0.0, 2.0]),
        yaw=jnp.asarray(0.0),
        mass=jnp.asarray(mass),
        inertia=body.inertia,
        g=robot.g,
        model=robot,
        allocation=Allocation.of(rotors),
        compensation=compensation,
    )
    x0 = fl.FreeState(
        p=jnp.asarray([0.0, 0.0, 2.0]),
        quat=jnp.asarray([1.0, 0.0, 0.0, 0.0]),
        v=jnp.zeros(3),
        w=jnp.zeros(3),
        q=sc.q0,
        dq=sc.dq0,
    )
    return FreeFlightScenario(
        robot=robot,
        rotors=rotors,
        thrust_max=jnp.full(8, 55.0),
        wind=Wind(
            force=jnp.zeros(3),
            gust_amplitude=jnp.asarray([GUST, 0.0, 0.0]),
            gust_frequency_hz=jnp.asarray([0.5, 0.0, 0.0]),
        ),
        flight=flight,
        arm=sc.controller,
        reference=sc.reference,
        disturbance=sc.disturbance,
        x0=x0,
        time_constant=jnp.asarray(lag) if lag > 0 else None,
    )


def run(compensation: str, t_final: float, lag: float = 0.02):
    base = scenario(compensation, lag)
    grid = np.array(list(itertools.product(PAYLOADS, WINDS)))
    steps, every = round(t_final / DT), round(0.05 / DT)

    def one(row):
        pm, wind = row[0], row[1]
        s = eqx.tree_at(lambda s: s.robot.chain.payload_mass, base, pm)
        s = eqx.tree_at(lambda s: s.flight.model.chain.payload_mass, s, pm)
        # The controller knows the payload's weight too (it is in the robot's mass).
        s = eqx.tree_at(lambda s: s.flight.mass, s, base.flight.mass + pm)
        s = eqx.tree_at(lambda s: s.wind.force, s, jnp.stack([wind, 0.0 * wind, 0.0 * wind]))
        tr = simulate_free(s, DT, steps, every)
        return free_metrics(tr, s, settle_time=2.0, tilt_bound=1.0, position_bound=5.0)

    return grid, jax.jit(jax.vmap(one))(jnp.asarray(grid))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=10.0)
    ap.add_argument("--out", default="out/coupled_hover")
    ap.add_argument("--lag", type=float, default=0.02, help="rotor time constant, s (0: none)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(FREE_METRIC_UNITS)
    shown = ["base_position_error_max", "tilt_max", "ee_error_rms_settled", "ee_error_max"]
    heads = [f"{k} ({FREE_METRIC_UNITS[k]}) worst / median" for k in shown]
    print("| compensation | " + " | ".join(heads) + " | saturated | diverged |")
    print("|---" * (len(shown) + 3) + "|")
    rows = []
    for comp in ("none", "static", "full"):
        t = time.perf_counter()
        grid, m = run(comp, a.t_final, a.lag)
        m = {k: np.asarray(v) for k, v in m.items()}
        cells = [f"{m[k].max():.3g} / {np.median(m[k]):.3g}" for k in shown]
        sat = f"{m['rotor_saturation_fraction'].max():.3g}"
        print(f"| {comp} | " + " | ".join(cells) + f" | {sat} | {int(m['diverged'].sum())} |"
              f"  ({time.perf_counter() - t:.0f} s)")  # fmt: skip
        for i, (pm, wind) in enumerate(grid):
            rows.append([comp, pm, wind] + [float(m[k][i]) for k in names])
    with open(out / "coupled_hover.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["compensation", "payload_mass", "wind_x"] + names)
        w.writerows(rows)
    print(f"wrote {out / 'coupled_hover.csv'}")


if __name__ == "__main__":
    main()
