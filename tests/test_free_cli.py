"""The free-flying robot through the configuration and the command (``base.motion = "free"``):
what ``ara-jax simulate`` writes, every bad input as one line naming its key, and the end
effector's wrench on the free body."""

import csv
import json
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import FREE_PD, nested

from ara_jax.app.main import main
from ara_jax.config.build import build_free_scenario
from ara_jax.config.schema import resolve
from ara_jax.model import floating as fl
from ara_jax.model.rotation import euler_from_quat, quat_from_euler, quat_to_rotation
from ara_jax.sim.free_flight import Aux, free_field

FREE = FREE_PD  # the robot every test here starts from (helpers.py)

#: trajectory.csv of a prescribed base, which a free base's keeps first.
TODAY = (
    "t q_1 q_2 dq_1 dq_2 qd_1 qd_2 e_1 e_2 tau_1 tau_2 lyapunov M_hat_norm M_norm C_hat_norm "
    "C_norm G_hat_norm G_norm dqd_1 dqd_2 weight_norm"
).split()


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.extended
def test_simulate_writes_the_whole_robot(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", write(tmp_path, FREE), "--out", str(out), "--animate"]) == 0
    for name in ("base.png", "side_view.png", "states.png", "torques.png", "errors.png"):
        assert (out / name).stat().st_size > 1000, name
    assert (out / "side_view.gif").read_bytes()[:4] == b"GIF8"
    with open(out / "trajectory.csv") as f:
        rows = list(csv.reader(f))
    head = rows[0]
    body = "base_x base_y base_z base_qw base_qx base_qy base_qz base_phi base_theta base_psi"
    assert head == TODAY + body.split() + [f"thrust_{k}" for k in range(1, 9)]
    a = np.asarray(rows[1:], float)
    col = {h: a[:, i] for i, h in enumerate(head)}
    assert len(a) == 5 and np.allclose(col["t"], [0, 0.05, 0.1, 0.15, 0.2])
    quat = a[:, head.index("base_qw") : head.index("base_qw") + 4]
    assert np.allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
    euler = a[:, head.index("base_phi") : head.index("base_phi") + 3]
    assert np.allclose(np.asarray(jax.vmap(euler_from_quat)(jnp.asarray(quat))), euler, atol=1e-12)
    assert np.allclose([col["base_x"][0], col["base_y"][0], col["base_z"][0]], [0, 0, 2])
    # At t = 0 the body rests level at its set point: the geometric controller asks for the
    # whole robot's weight (16 kg body, two 1 kg links, 0.5 kg payload), no lag in between.
    thrust0 = sum(col[f"thrust_{k}"][0] for k in range(1, 9))
    assert thrust0 == pytest.approx(18.5 * 9.81, rel=1e-12)
    m = json.loads((out / "metrics.json").read_text())
    for k in (
        "base_position_error_rms",
        "base_position_error_max",
        "tilt_max",
        "ee_error_rms_settled",
        "ee_error_max",
        "rotor_saturation_fraction",
        "thrust_min",
        "thrust_max_used",
    ):
        assert isinstance(m[k], float) and m["units"][k], k
    assert m["diverged"] is False and m["run"]["base"] == "free"
    assert len(m["reference_peak_thrust"]) == 8 and m["units"]["reference_peak_thrust"] == "N"
    assert m["thrust_max_used"] == pytest.approx(a[:, -8:].max(), rel=1e-12)
    assert m["tilt_max"] < 0.05 and m["base_position_error_max"] < 0.05
    said = capsys.readouterr().out
    assert "base_position_error_max" in said and "(min, max over the rotors)" in said


BAD = [
    ("base", "mass = -1.0", "base.mass: expected a finite number > 0, got -1.0"),
    (
        "base",
        "inertia = [[1.0, 0.2, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
        "base.inertia: expected a symmetric matrix",
    ),
    ("base", "inertia = [1.0, 1.0, 3.0]", "base.inertia: principal values"),
    (
        "rotors",
        "positions = [[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0]]",
        "rotors.positions: the layout produces only 3",
    ),
    ("rotors", "spin = 1.0", "rotors.positions: the layout produces only 3"),
    (
        "rotors",
        "positions = [[1.0, 0, 0], [0.0, 1.0], [-1.0, 0, 0], [0, -1.0, 0]]",
        "rotors.positions: point 2 of 4 is [0.0, 1.0]; expected [x, y, z]",
    ),
    ("rotors", "thrust_max = [50.0, 50.0]", "rotors.thrust_max: expected one number or 8"),
    ("rotors", "thrust_max = 20.0", "rotors.thrust_max: hovering level with the arm at"),
    ("sim", "solver = 'tsit5'", "sim.solver: a free base runs a manifold Runge-Kutta step"),
    ("actuator", "rate_max = [1e4, 1e4]", "controller.control_rate_hz: actuator.rate_max limits"),
    ("sensor", "q_noise_std = [1e-4, 1e-4]", "controller.control_rate_hz: a [sensor] reads"),
    ("flight", "rate_hz = 300.0", "flight.rate_hz: expected a rate whose period is a whole"),
    ("payload_step", "time = 1.0", "payload_step.mass: a payload step needs both time and mass"),
    ("payload_step", "time = 20.0\nmass = 1.0", "payload_step.time: expected a time within"),
    ("payload_step", "time = 1.0\nmass = 40.0", "payload_step.mass: hovering with a 40 kg"),
]


@pytest.mark.parametrize("table, line, expect", BAD, ids=[f"{t}-{i}" for i, (t, _, _) in
                                                         enumerate(BAD)])  # fmt: skip
def test_bad_free_input_is_one_line_naming_the_key(tmp_path, capsys, table, line, expect):
    tables = {"plant": 'model = "physical"', "base": 'motion = "free"'}
    tables[table] = tables.get(table, "") + "\n" + line
    text = "".join(f"[{k}]\n{v}\n" for k, v in tables.items())
    assert main(["validate", write(tmp_path, text)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0], err


@pytest.mark.extended
def test_torque_limit_on_the_free_base(tmp_path):
    """actuator.tau_max on a free base: the arm receives the clipped command (trajectory.csv's
    tau, metrics' max_abs_torque), and the run is still the whole robot's."""
    text = FREE.replace('kind = "pd"', 'kind = "pd"\n[actuator]\ntau_max = [12.0, 5.0]')
    out = tmp_path / "lim"
    assert main(["simulate", write(tmp_path, text), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["max_abs_torque"][0] == pytest.approx(12.0, rel=1e-12)
    assert m["max_abs_torque"][1] == pytest.approx(5.0, rel=1e-12)  # both at their limits
    with open(out / "trajectory.csv") as f:
        rows = list(csv.reader(f))
    tau = np.asarray(rows[1:], float)[:, rows[0].index("tau_1") : rows[0].index("tau_1") + 2]
    assert np.all(np.abs(tau) <= [12.0, 5.0])
    assert m["diverged"] is False


def test_motor_lag_on_the_free_base(tmp_path):
    """actuator.time_constant on a free base: the joints receive the lag's output, whose rate is
    (u - tau) / T of the limited command u, and which starts at zero torque as on a prescribed
    base (trajectory.csv's first tau); the joints' accelerations are those of that torque."""
    lag = "[actuator]\ntau_max = [12.0, 5.0]\ntime_constant = [0.02, 0.01]"
    text = FREE.replace('kind = "pd"', 'kind = "pd"\n' + lag)
    out = tmp_path / "lag"
    assert main(["simulate", write(tmp_path, text), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["diverged"] is False
    with open(out / "trajectory.csv") as f:
        rows = list(csv.reader(f))
    i = rows[0].index("tau_1")
    tau = np.asarray(rows[1:], float)[:, i : i + 2]
    assert np.all(tau[0] == 0.0) and np.all(np.abs(tau[1:]) > 0)
    cfg = resolve(tomllib.loads(text))
    sc = build_free_scenario(cfg, jnp.float64)
    x, held = sc.x0, jnp.asarray([3.0, -2.0])
    aux = Aux(sc.arm.init(jnp.float64), (), held)
    (_, _, ddq), daux = free_field(sc, 0.0, x, aux)
    cmd, _ = sc.arm(0.0, x.q, x.dq, sc.reference(0.0), aux.ctrl)
    u = np.clip(np.asarray(cmd), -np.array([12.0, 5.0]), [12.0, 5.0])
    np.testing.assert_allclose(daux.arm, (u - np.asarray(held)) / [0.02, 0.01], rtol=1e-12)
    # the same state with the lag already at u: the joints then see u, and accelerate otherwise
    (_, _, ddq_u), _ = free_field(sc, 0.0, x, aux._replace(arm=jnp.asarray(u)))
    assert np.max(np.abs(np.asarray(ddq_u) - np.asarray(ddq))) > 1e-3


def test_hover_thrust_line_gives_the_needed_thrust(tmp_path, capsys):
    """The static hover figure: each rotor's share of the weight and of the arm's moment."""
    text = '[plant]\nmodel = "physical"\n[base]\nmotion = "free"\n[rotors]\nthrust_max = 20.0\n'
    assert main(["validate", write(tmp_path, text)]) == 2
    line = capsys.readouterr().err
    # The defaults: a 16 kg body and 2 kg of links at q = [0.1, 0.11] on eight rotors.
    cfg = resolve(nested({"plant.model": "physical", "base.motion": "free"}))
    from ara_jax.config.free import hover_thrust

    need = hover_thrust(cfg)
    assert need.sum() == pytest.approx(18.0 * 9.81, rel=1e-12)
    assert f"{need.min():.1f} to {need.max():.1f} N per rotor" in line


def test_free_keys_elsewhere_are_notices_and_a_flight_controller_an_error(tmp_path, capsys):
    hover = (
        '[plant]\nmodel = "physical"\n[base]\nmotion = "hover"\nmass = 3.0\n'
        "[rotors]\nthrust_max = 30.0\n[initial]\nbase_position = [0.0, 0.0, 1.0]\n"
    )
    assert main(["validate", write(tmp_path, hover)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all("notice" in e and "only base.motion = 'free'" in e for e in err)
    assert main(["validate", write(tmp_path, "[flight]\nkx = [1.0, 1.0, 1.0]\n")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "flight: a flight controller needs base.motion = 'free'" in err[0]
    sweep = (
        '[plant]\nmodel = "physical"\n[base]\nmotion = "free"\n'
        '[sweep.axes]\n"plant.payload_mass" = {values = [0.0, 1.0]}\n'
    )
    # A free base's sweep validates, and its axes are checked as a prescribed base's are.
    assert main(["validate", write(tmp_path, sweep)]) == 0
    capsys.readouterr()
    path = write(tmp_path, sweep + '"wind.forse[0]" = {values = [0.0, 1.0]}\n')
    for argv in (["validate", path], ["sweep", path, "--out", str(tmp_path / "o")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "sweep.axes.wind.forse[0]: unknown key" in err[0], err
    assert not (tmp_path / "o").exists()


def test_the_end_effectors_wrench_pushes_the_whole_robot_back():
    """``disturbance.wrench`` V is what the end effector exerts on what it holds (earth frame,
    Eqs. 19-20), so the robot feels -V there: with gravity, rotors and wind off and the robot
    at rest, its linear momentum changes at -F and its angular momentum about the earth origin
    at tip x (-F) - M, whatever the arm's own (internal) torques."""
    V = np.array([3.0, -2.0, 5.0, 0.7, -1.1, 0.4])
    cfg = resolve(
        nested(
            {
                "plant.model": "physical",
                "plant.mount": [0.1, 0.05, -0.15],
                "plant.g": 0.0,
                "plant.payload_mass": 0.7,
                "disturbance.wrench": V.tolist(),
                "base.motion": "free",
                "base.com": [0.02, -0.01, 0.03],
                "flight.kind": "open_loop",
                "flight.thrust": 0.0,
                "initial.q": [0.4, -0.9],
                "initial.base_position": [0.3, -0.2, 1.5],
                "initial.base_euler": [0.3, -0.2, 0.9],
                "rotors.thrust_max": 55.0,
            }
        )
    )
    sc = build_free_scenario(cfg, jnp.float64)
    assert sc.tip_wrench
    x = sc.x0
    (dv, dw, ddq), _ = free_field(sc, 0.0, x, Aux(sc.arm.init(jnp.float64), ()))
    R = quat_to_rotation(x.quat)
    dnu = jnp.concatenate([dw, R.T @ dv, ddq])  # at rest: w x v = 0
    nu0 = jnp.zeros_like(dnu)
    robot = sc.robot
    _, (dlin, dang) = jax.jvp(lambda n: fl.momentum(robot, x.p, R, x.q, n), (nu0,), (dnu,))
    tip = x.p + R @ fl.tip_position(robot.chain, x.q)
    np.testing.assert_allclose(dlin, -V[:3], rtol=0, atol=1e-10)
    np.testing.assert_allclose(dang, np.cross(tip, -V[:3]) - V[3:], rtol=0, atol=1e-10)
    # The free base starts where initial.base_* put it.
    np.testing.assert_allclose(x.quat, quat_from_euler(jnp.asarray([0.3, -0.2, 0.9])), atol=0)


def test_open_loop_arm_and_flight_from_the_configuration_equal_mujoco():
    """The command's path with both open-loop kinds (constant inputs: MuJoCo holds its controls
    over a step, ours are evaluated at every stage) against MuJoCo's free joint and hinges with
    the same robot as MJCF: RK4 at dt = 1e-4 for 0.5 s from a tilted, moving, turning start,
    asymmetric thrusts; body position, rotation and joints agree to 1e-8."""
    mujoco = pytest.importorskip("mujoco")
    from ara_jax.app.run import run
    from ara_jax.model.mjcf import to_mjcf

    thrust = [30.0, 24.0, 18.0, 21.0, 27.0, 16.0, 25.0, 20.0]
    tau = [6.0, -4.0]
    flat = {
        "plant.model": "physical",
        "plant.mount": [0.05, 0.02, -0.15],
        "plant.payload_mass": 0.5,
        "disturbance.coulomb": [0.0, 0.0],
        "controller.kind": "open_loop",
        "controller.tau": tau,
        "base.motion": "free",
        "base.com": [0.01, -0.02, 0.03],
        "flight.kind": "open_loop",
        "flight.thrust": thrust,
        "initial.q": [0.4, -0.7],
        "initial.dq": [0.5, -1.0],
        "initial.base_position": [0.1, -0.2, 1.0],
        "initial.base_euler": [0.2, -0.3, 0.5],
        "initial.base_velocity": [0.5, 0.1, -0.2],
        "initial.base_rates": [0.3, -0.5, 1.0],
        "sim.t_final": 0.5,
        "sim.dt": 1e-4,
        "sim.save_dt": 0.05,
        "sim.settle_time": 0.0,
    }
    cfg = resolve(nested(flat))
    tr = run(cfg).trajectory
    sc = build_free_scenario(cfg, jnp.float64)
    model = mujoco.MjModel.from_xml_string(
        to_mjcf(sc.robot, sc.rotors, timestep=1e-4, integrator="RK4")
    )
    data = mujoco.MjData(model)
    x0 = sc.x0
    data.qpos[:] = np.concatenate([x0.p, x0.quat, x0.q])
    data.qvel[:] = np.concatenate([x0.v, x0.w, x0.dq])
    data.ctrl[:] = np.concatenate([thrust, tau])
    for _ in range(5000):
        mujoco.mj_step(model, data)
    R = np.asarray(quat_to_rotation(jnp.asarray(tr["base_quat"][-1])))
    R_mj = np.asarray(quat_to_rotation(jnp.asarray(data.qpos[3:7])))
    assert np.abs(R_mj - np.asarray(quat_to_rotation(x0.quat))).max() > 0.3  # it turned
    np.testing.assert_allclose(tr["base_p"][-1], data.qpos[:3], atol=1e-8)
    np.testing.assert_allclose(R, R_mj, atol=1e-8)
    np.testing.assert_allclose(tr["q"][-1], data.qpos[7:], atol=1e-8)
    np.testing.assert_allclose(tr["tau"], np.broadcast_to(tau, tr["tau"].shape), rtol=0)


def test_open_loop_arm_torque_is_the_configured_sine(tmp_path):
    """On a prescribed base too: the torque the arm receives is ``tau + A sin(2 pi f t)``, held
    over each control sample when sampled."""
    from ara_jax.app.run import run

    flat = {
        "controller.kind": "open_loop",
        "controller.tau": [5.0, -2.0],
        "controller.tau_amplitude": [3.0, 1.5],
        "controller.tau_frequency_hz": [2.0, 0.5],
        "controller.control_rate_hz": 100.0,
        "sim.t_final": 0.2,
        "sim.save_dt": 0.01,
        "sim.settle_time": 0.0,
    }
    tr = run(resolve(nested(flat))).trajectory
    t = tr["t"]
    want = np.asarray([5.0, -2.0]) + np.asarray([3.0, 1.5]) * np.sin(
        2 * np.pi * np.asarray([2.0, 0.5]) * t[:, None]
    )
    np.testing.assert_allclose(tr["tau"], want, rtol=0, atol=1e-5)


def _synthetic_free_trajectory(n=41, k=4):
    """A free base's saved samples as trajectory.csv's arrays (what the figures read): the body
    moving on a known curve, rotors 1 and 3 (and 2 and 4) giving the same thrust."""
    t = np.linspace(0.0, 2.0, n)
    p = np.stack([0.1 * np.sin(t), 0.05 * t, 2.0 - 0.02 * t**2], axis=1)
    half = 0.05 * t
    quat = np.stack([np.cos(half), np.sin(half), 0 * t, 0 * t], axis=1)  # a roll of t/10 rad
    thrust = np.stack([40 + t, 42 - t, 40 + t, 42 - t], axis=1)[:, :k]
    rot = np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0], [0, -1.0, 0]])
    arm = np.array([[0.0, 0, -0.15], [0.3, 0, -0.4], [0.6, 0, -0.5]])
    return {
        "t": t, "base_p": p, "base_quat": quat, "thrust": thrust, "thrust_max": np.full(k, 55.0),
        "rotor_points": p[:, None] + rot[None], "arm_points": p[:, None] + arm[None],
    }  # fmt: skip


@pytest.mark.check
def test_the_free_base_figures_draw_what_they_say():
    """base.png's panels are the body's error from the set point per axis, its tilt and each
    rotor's thrust (mirror pairs one line, named together) with the limit, each labelled;
    side_view.png draws the end effector at each instant where the trajectory has it and says
    the instant's time beside it. Checked on the figure's own data, not its file size."""
    from ara_jax.app import figures as figs

    tr = _synthetic_free_trajectory()
    set_point = np.array([0.0, 0.0, 2.0])
    fig = figs.plot_free_base(tr, set_point, "The body", settle_time=1.0)
    pos, tilt, thrust = fig.axes[:3]
    for line, i in zip(pos.get_lines()[:3], range(3)):
        np.testing.assert_allclose(line.get_ydata(), tr["base_p"][:, i] - set_point[i])
    assert [t.get_text() for t in pos.get_legend().get_texts()] == ["x", "y", "z"]
    np.testing.assert_allclose(tilt.get_lines()[0].get_ydata(), tr["t"] / 10, atol=1e-12)
    names = [t.get_text() for t in thrust.get_legend().get_texts()]
    assert names == ["rotors 1 and 3", "rotors 2 and 4", "thrust limit"], names
    limit = [ln for ln in thrust.get_lines() if ln.get_label() == "thrust limit"]
    assert len(limit) == 1 and np.allclose(limit[0].get_ydata(), 55.0)
    assert pos.get_ylabel() == "position error (m)" and thrust.get_ylabel() == "thrust (N)"
    assert "settle time (1 s)" in [t.get_text() for t in tilt.get_legend().get_texts()]

    fig = figs.plot_side_view(tr, "Side view", instants=5)
    (ax,) = fig.axes
    tips = [ln for ln in ax.get_lines() if ln.get_marker() == "s" and len(ln.get_xdata()) == 1]
    picks = np.unique(np.linspace(0, len(tr["t"]) - 1, 5).round().astype(int))
    assert len(tips) == len(picks)
    for ln, i in zip(tips, picks):
        assert (ln.get_xdata()[0], ln.get_ydata()[0]) == pytest.approx(
            (tr["arm_points"][i, -1, 0], tr["arm_points"][i, -1, 2])
        )
    said = [a.get_text() for a in ax.texts]
    assert said == [f"{tr['t'][i]:.2g} s" for i in picks], said
    assert ax.get_xlabel() == "x (m, earth)" and ax.get_ylabel() == "z (m, earth)"


def test_the_animated_side_view_moves_with_the_robot():
    """The GIF has a frame per picked sample at the asked rate, and each frame draws the robot
    where it is: a robot sliding 1 m along x has its end effector (the red square) 1 m further
    right in the last frame than in the first, at the axes' scale."""
    import io

    from PIL import Image, ImageSequence

    from ara_jax.app.figures import animate_side_view

    n = 41
    s = np.linspace(0.0, 1.0, n)[:, None]  # the slide, m
    rotors = np.array([[-0.5, 0, 0.0], [0.5, 0, 0.0]])
    arm = np.array([[0.0, 0, -0.1], [0.4, 0, -0.1], [0.8, 0, -0.1]])
    shift = lambda pts: pts[None] + np.pad(s, ((0, 0), (0, 2)))[:, None, :]  # noqa: E731
    traj = {"t": np.linspace(0, 2, n), "rotor_points": shift(rotors), "arm_points": shift(arm),
            "base_p": np.pad(s, ((0, 0), (0, 2)))}  # fmt: skip
    gif = Image.open(io.BytesIO(animate_side_view(traj, fps=10, frames=20)))
    frames = [np.asarray(f.convert("RGB"), int) for f in ImageSequence.Iterator(gif)]
    assert len(frames) == 20 and gif.info["duration"] == 100

    def near(frame, rgb, tol=30):
        return np.abs(frame - rgb).sum(axis=2) < tol

    red, body = (214, 39, 40), (64, 64, 64)  # C3 (the end effector's square), "0.25" (the body)
    grey = near(frames[0], body)
    row = grey[np.argmax(grey.sum(axis=1))]  # the body's line is horizontal: the fullest row
    edges = np.flatnonzero(np.diff(np.concatenate([[0], row.astype(int), [0]])))
    per_m = np.max(edges[1::2] - edges[::2]) / 1.0  # its longest run: the rotors' 1 m span
    x_red = [np.nonzero(near(f, red))[1].mean() for f in (frames[0], frames[-1])]
    assert x_red[1] - x_red[0] == pytest.approx(1.0 * per_m, rel=0.05)  # 1 m to the right
