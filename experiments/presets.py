"""The free-flying presets measured by the feasibility check (docs/free_flight.md §9).

    python experiments/presets.py

For each ``base.preset`` and payloads from none to the preset's largest (2 kg on the heavy
robot, 0.25 kg on the small: the paper's 2 kg scaled), the configuration's own check
(``reference_peak_thrust``: each rotor's thrust that holds the body still and level while the
arm follows the preset's reference, from the coupled inverse dynamics, over the run's horizon)
against ``rotors.thrust_max``: the margin the issue asks to be at least 20%, and the lowest
thrust (a negative one: no rotor can pull). Also the arm's ``reference_peak_torque``.
"""

import jax.numpy as jnp

from ara_jax.app.run import free_feasibility
from ara_jax.config.build import build_free_scenario
from ara_jax.config.load import config_dtype
from ara_jax.config.schema import resolve
from ara_jax.sim.free_flight import reference_thrust

PAYLOADS = {"heavy": (0.0, 1.0, 2.0), "small": (0.0, 0.125, 0.25)}


def main():
    print("| preset | payload kg | robot kg | thrust min N | thrust peak N | thrust_max N | margin "
          "| arm peak torque N m |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for name, payloads in PAYLOADS.items():
        for pm in payloads:
            cfg = resolve({"base": {"preset": name}, "plant": {"payload_mass": pm}})
            sc = build_free_scenario(cfg, config_dtype(cfg))
            peaks, _ = free_feasibility(cfg, sc)
            thrust, torque = peaks["reference_peak_thrust"], peaks["reference_peak_torque"]
            t = jnp.linspace(0.0, float(cfg["sim.t_final"]), 2001, dtype=sc.x0.v.dtype)
            lowest = float(jnp.min(reference_thrust(sc.robot, sc.rotors, sc.reference, t)))
            t_max = float(cfg["rotors.thrust_max"])
            mass = float(cfg["base.mass"]) + sum(cfg["plant.m"]) + pm
            print(f"| {name} | {pm:g} | {mass:.3g} | {lowest:.2f} | {max(thrust):.2f} | "
                  f"{t_max:g} | {t_max / max(thrust) - 1:.0%} | "
                  f"{torque[0]:.3g} / {torque[1]:.3g} |")  # fmt: skip


if __name__ == "__main__":
    main()
