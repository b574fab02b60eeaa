"""``base.preset``: the whole robots, their feasibility with margin, the small robot's dynamic
similarity to the paper's arm, and how a config's own keys sit on top of a preset."""

import jax.numpy as jnp
import numpy as np
import pytest

from ara_jax.app.main import main
from ara_jax.config.build import build_free_scenario
from ara_jax.config.presets import LENGTH, MASS, PRESETS, froude, preset_controller
from ara_jax.config.schema import resolve
from ara_jax.sim.free_flight import reference_peaks, reference_thrust

#: Each preset's largest payload: the paper's 2 kg, scaled by mass on the small robot.
PAYLOAD = {"heavy": 2.0, "small": 2.0 * MASS}


def test_froude_reads_the_declared_units():
    T = LENGTH**0.5
    assert froude("N m s/rad") == pytest.approx(MASS * LENGTH * T, rel=1e-15)
    assert froude("1/s^2") == pytest.approx(1 / LENGTH, rel=1e-15)
    assert froude("kg m^2") == pytest.approx(MASS * LENGTH**2, rel=1e-15)
    assert froude("N m/(rad s)") == pytest.approx(MASS * LENGTH / T, rel=1e-15)
    assert froude("Hz") == pytest.approx(1 / T, rel=1e-15) and froude("rad") == 1.0
    with pytest.raises(ValueError, match="furlong"):
        froude("furlong/s")


@pytest.mark.parametrize("name", list(PRESETS))
def test_each_preset_hovers_its_reference_with_a_20_percent_margin(name):
    """The configuration's own feasibility figure at the preset's largest payload: every
    rotor's peak thrust at most thrust_max / 1.2, and no rotor asked to pull, over the whole
    horizon (float64)."""
    cfg = resolve({"base": {"preset": name}, "plant": {"payload_mass": PAYLOAD[name]}})
    assert cfg["base.motion"] == "free" and cfg["sim.precision"] == "float64"
    sc = build_free_scenario(cfg, jnp.float64)
    t_final = float(cfg["sim.t_final"])
    _, thrust = reference_peaks(sc, t_final)
    assert float(jnp.max(thrust)) * 1.2 <= float(cfg["rotors.thrust_max"])
    t = jnp.linspace(0.0, t_final, 4001, dtype=jnp.float64)
    assert float(jnp.min(reference_thrust(sc.robot, sc.rotors, sc.reference, t))) > 0.0


def test_the_small_arm_is_the_papers_arm_scaled():
    """Dynamic similarity: with the body held, the small arm's joint torques along its
    (time-scaled) reference are the heavy arm's times mass x length at the corresponding
    instants (friction included), to 1e-12; its gains are the paper's scaled by their units."""
    T = LENGTH**0.5
    out = {}
    for name in PRESETS:
        cfg = resolve({"base": {"preset": name}, "plant": {"payload_mass": PAYLOAD[name]}})
        sc = build_free_scenario(cfg, jnp.float64)
        scale = 1.0 if name == "heavy" else T
        out[name] = np.asarray(reference_peaks(sc, 2.0 * scale, 1e-3 * scale)[0])
    np.testing.assert_allclose(out["small"], out["heavy"] * MASS * LENGTH, rtol=1e-12)
    g = preset_controller("small", "adaptive_rbf")
    heavy = resolve({"base": {"preset": "heavy"}})
    assert g["Kp"] == pytest.approx(np.asarray(heavy["controller.Kp"]) * MASS * LENGTH * T)
    assert g["mu"] == pytest.approx(np.asarray(heavy["controller.mu"]) / T)
    assert g["rbf"]["gamma_G"] == pytest.approx(7.0 * MASS * LENGTH)
    assert preset_controller("heavy", "pd") == {}


def test_a_configs_own_keys_sit_on_top_of_the_preset(tmp_path, capsys):
    cfg = resolve({"base": {"preset": "small"}, "rotors": {"thrust_max": 15.0},
                   "controller": {"kind": "pd", "Kp": [3.0, 2.0]}})  # fmt: skip
    assert cfg["rotors.thrust_max"] == 15.0
    assert np.asarray(cfg["rotors.positions"]).shape == (4, 3)  # the preset's quad
    assert cfg["controller.Kp"].tolist() == [3.0, 2.0]
    assert cfg["controller.Kd"] == pytest.approx(preset_controller("small", "pd")["Kd"])
    assert cfg["plant.l"].tolist() == [LENGTH] * 2 and cfg["base.mass"] == 16.0 * MASS
    # A preset is a flying robot: another motion is refused, naming the preset.
    p = tmp_path / "c.toml"
    p.write_text('[plant]\nmodel = "physical"\n[base]\npreset = "small"\nmotion = "hover"\n')
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "base.preset: 'small' is a free-flying robot" in err[0], err
    p.write_text('[base]\npreset = "tiny"\n')
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "base.preset" in err[0] and "'small'" in err[0], err
