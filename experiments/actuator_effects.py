"""Where anti-windup and leakage matter (docs/actuator.md): a saturated step, a long noisy run.

python experiments/actuator_effects.py anti-windup   # overshoot and settling, float64
python experiments/actuator_effects.py leakage       # RBF weight norm over 40 s with noise
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from ara_jax.config import build_scenario, resolve, sim_settings
from ara_jax.sim import simulate

jax.config.update("jax_enable_x64", True)  # a program of its own: float64 as the command runs

SIM = jax.jit(simulate, static_argnums=(1, 2))


def nested(flat):
    out = {}
    for k, v in flat.items():
        node = out
        *head, last = k.split(".")
        for p in head:
            node = node.setdefault(p, {})
        node[last] = v
    return out


def run(flat, dtype):
    cfg = resolve(nested(flat))
    return SIM(build_scenario(cfg, dtype), sim_settings(cfg), True)


def anti_windup():
    print("anti_windup  gain  overshoot (rad)   settled within 0.02 rad at (s)  settled RMS (rad)")
    for kind, gain in (
        ("none", 1.0),
        ("conditional", 1.0),
        ("back_calculation", 1.0),
        ("back_calculation", 10.0),
    ):
        flat = {
            "controller.kind": "robust",
            "controller.anti_windup": kind,
            "reference.amplitude": [0.0, 0.0],
            "reference.offset": [1.2, 0.8],
            "initial.q": [0.0, 0.0],
            "actuator.tau_max": [130.0, 70.0],
            "sim.t_final": 4.0,
            "sim.save_dt": 0.005,
            "sim.settle_time": 3.0,
            "sim.precision": "float64",
        }
        if kind == "back_calculation":
            flat["controller.anti_windup_gain"] = gain
        out = run(flat, jnp.float64)
        e = np.asarray(out.trajectory.qd - out.trajectory.q)
        t = np.asarray(out.trajectory.t)
        outside = np.abs(e) > 0.02
        settle = [t[np.nonzero(outside[:, k])[0].max()] for k in range(2)]
        print(
            f"{kind:17s} {gain:4g}  {np.max(-e, 0).round(4)}  {np.round(settle, 3)}  "
            f"{np.asarray(out.metrics.rms_error_settled).round(5)}"
        )


def leakage():
    print("leakage  precision    weight norm at 0, 2, 5, 10, 20, 30, 40 s   settled RMS error")
    for leak in (None, 0.05, 0.2):
        for precision in ("compensated", "float64"):
            flat = {
                "controller.control_rate_hz": 1000.0,
                "sensor.q_noise_std": [3e-4, 3e-4],
                "sensor.dq_estimate": "difference",
                "sensor.seed": 1,
                "sim.t_final": 40.0,
                "sim.save_dt": 0.5,
                "sim.settle_time": 2.0,
                "sim.precision": precision,
            }
            if leak is not None:
                flat["controller.rbf.leakage"] = leak
            out = run(flat, jnp.float64 if precision == "float64" else jnp.float32)
            w = np.asarray(out.trajectory.diagnostics[:, 7])
            print(
                f"{leak!s:7s}  {precision:11s}  {w[[0, 4, 10, 20, 40, 60, 80]].round(2)}  "
                f"{np.asarray(out.metrics.rms_error_settled).round(5)}"
            )


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "anti-windup"
    {"anti-windup": anti_windup, "leakage": leakage}[what]()
