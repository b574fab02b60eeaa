"""The free-flying robot's model (ara_jax.model.floating, docs/free_flight.md) against
independent references: the energy route (Hamel's equations by autodiff), Pinocchio's
free-flyer model, MuJoCo's free joint, and the conservation laws; float64 throughout."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import make, nested

from ara_jax._errors import ConfigError
from ara_jax.config.build import build_free_scenario
from ara_jax.config.schema import resolve
from ara_jax.control.flight import Allocation, allocation_matrix, allocation_rank
from ara_jax.model import floating as fl
from ara_jax.model import kinematics as kin
from ara_jax.model.kinematics import R_B0, rotation_zyx
from ara_jax.model.mjcf import to_mjcf
from ara_jax.model.plants import TABLE2
from ara_jax.model.rotation import (
    euler_from_quat,
    quat_exp,
    quat_from_euler,
    quat_integrate,
    quat_multiply,
    quat_to_rotation,
)
from ara_jax.sim.free_flight import (
    free_flyer,
    hover_wrench,
    reference_thrust,
    simulate_free,
)
from ara_jax.sim.free_metrics import free_metrics


def _rotation(rv):
    return np.asarray(quat_to_rotation(quat_exp(jnp.asarray(rv, float))))


def _inertia(rng, principal):
    """A physical inertia (kg m^2): given principal values turned by a random rotation."""
    Q = _rotation(rng.normal(size=3) * 0.5)
    return Q @ np.diag(principal) @ Q.T


def robot(n, seed=0, payload=0.7, g=9.81):
    """An n-link robot with every inertia full (off-diagonal terms), off-centre masses."""
    rng = np.random.default_rng(seed)
    links = [_inertia(rng, np.array([0.01, 0.08, 0.085]) * rng.uniform(0.5, 1.5)) for _ in range(n)]
    return fl.FreeFlyer(
        body=fl.FreeBody(
            mass=jnp.asarray(8.0),
            inertia=jnp.asarray(_inertia(rng, [0.30, 0.35, 0.55])),
            com=jnp.asarray([0.01, -0.02, 0.03]),
        ),
        chain=fl.Chain(
            m=jnp.asarray(rng.uniform(0.5, 1.5, n)),
            l=jnp.asarray(rng.uniform(0.4, 0.8, n)),
            lc=jnp.asarray(rng.uniform(0.15, 0.35, n)),
            inertia=jnp.asarray(np.array(links)),
            payload_mass=jnp.asarray(payload),
            payload_inertia=jnp.asarray(np.diag([1e-3, 2e-3, 1.5e-3])),
            mount=jnp.asarray([0.02, -0.01, -0.15]),
        ),
        g=jnp.asarray(g),
    )


QUAD = fl.Rotors(
    positions=jnp.asarray([[0.4, 0.0, 0.0], [0.0, 0.4, 0.0], [-0.4, 0.0, 0.0], [0.0, -0.4, 0.0]]),
    spin=jnp.asarray([1.0, -1.0, 1.0, -1.0]),
    yaw_coefficient=jnp.asarray(0.016),
)


def random_states(rng, n, count):
    quat = rng.normal(size=(count, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return (
        rng.normal(size=(count, 3)),
        quat,
        rng.normal(size=(count, n)) * 1.5,
        rng.normal(size=(count, 6 + n)) * 2.0,
    )


# --------------------------------------------------------------------------- attitude
@pytest.mark.check
def test_quaternion_euler_and_rotation_agree_with_eq1():
    rng = np.random.default_rng(3)
    for _ in range(20):
        euler = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        quat = quat_from_euler(jnp.asarray(euler))
        assert abs(float(quat @ quat) - 1.0) < 1e-14
        np.testing.assert_allclose(quat_to_rotation(quat), rotation_zyx(euler), atol=1e-14)
        np.testing.assert_allclose(euler_from_quat(quat), euler, atol=1e-12)
    # exp of a rotation vector composes as the rotation matrices do, also near zero.
    for rv in ([0.3, -0.2, 0.5], [1e-9, 0.0, -2e-9], [0.0, 0.0, 0.0]):
        a = jnp.asarray(rv)
        R = _rotation(rv)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
        np.testing.assert_allclose(R @ np.asarray(a), np.asarray(a), atol=1e-15)  # the axis
    q0 = quat_from_euler(jnp.asarray([0.1, 0.2, 0.3]))
    step = quat_integrate(q0, jnp.asarray([0.0, 0.0, 0.25]))
    np.testing.assert_allclose(
        quat_to_rotation(step), quat_to_rotation(q0) @ _rotation([0, 0, 0.25]), atol=1e-15
    )
    np.testing.assert_allclose(quat_multiply(q0, quat_exp(jnp.zeros(3))), q0, atol=1e-16)


# --------------------------------------------------------------------------- the two routes
def test_crba_and_rnea_equal_the_energy_route(n=3):
    """H and h of the algorithms equal the Hessian of the kinetic energy and Hamel's equations
    (autodiff of the energies, built on point velocities only), and forward dynamics inverts
    inverse dynamics, at 20 random states of a 3-link arm (Pinocchio checks 2 links too)."""
    r = robot(n, seed=n)
    rng = np.random.default_rng(10 + n)
    p, quat, q, nu = random_states(rng, n, 20)
    dnu = rng.normal(size=nu.shape)

    @jax.jit
    def both(p, quat, q, nu, dnu):
        R = quat_to_rotation(quat)
        H, h = fl.mass_matrix(r, q), fl.bias(r, R, q, nu)
        He, he = fl.energy_route(r, p, R, q, nu)
        u = fl.inverse_dynamics(r, R, q, nu, dnu)
        return H, h, He, he, u, fl.forward_dynamics(r, R, q, nu, u)

    for k in range(len(p)):
        H, h, He, he, u, dnu_back = both(p[k], quat[k], q[k], nu[k], dnu[k])
        np.testing.assert_allclose(H, He, atol=1e-12)
        np.testing.assert_allclose(h, he, atol=1e-11)
        np.testing.assert_allclose(u, H @ dnu[k] + h, atol=1e-11)
        np.testing.assert_allclose(dnu_back, dnu[k], atol=1e-10)
        assert np.all(np.linalg.eigvalsh(H) > 0)


# --------------------------------------------------------------------------- Pinocchio
def _pinocchio(pin, r):
    ch, b = r.chain, r.body
    model = pin.Model()
    model.gravity = pin.Motion(np.array([0.0, 0.0, -float(r.g)]), np.zeros(3))
    j = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    model.appendBodyToJoint(
        j, pin.Inertia(float(b.mass), np.asarray(b.com), np.asarray(b.inertia)), pin.SE3.Identity()
    )
    for i in range(ch.n):
        if i == 0:
            place = pin.SE3(np.asarray(R_B0), np.asarray(ch.mount))
        else:
            place = pin.SE3(np.eye(3), np.array([float(ch.l[i - 1]), 0.0, 0.0]))
        j = model.addJoint(j, pin.JointModelRZ(), place, f"q{i + 1}")
        inertia = pin.Inertia(
            float(ch.m[i]), np.array([float(ch.lc[i]), 0.0, 0.0]), np.asarray(ch.inertia[i])
        )
        if i == ch.n - 1:
            inertia = inertia + pin.Inertia(
                float(ch.payload_mass),
                np.array([float(ch.l[i]), 0.0, 0.0]),
                np.asarray(ch.payload_inertia),
            )
        model.appendBodyToJoint(j, inertia, pin.SE3.Identity())
    return model


@pytest.mark.parametrize("n", [2, 3])
def test_mass_matrix_and_nonlinear_effects_equal_pinocchio(n):
    """Pinocchio's free-flyer model of the same robot: q = [p, quat (w last), q], v = [v, w,
    dq] both body axes. After that map, M and the nonlinear effects agree at 100 random
    states to 1e-10."""
    pin = pytest.importorskip("pinocchio")
    r = robot(n, seed=20 + n)
    model = _pinocchio(pin, r)
    data = model.createData()
    p, quat, q, nu = random_states(np.random.default_rng(30 + n), n, 100)
    H, h = jax.jit(
        jax.vmap(
            lambda quat, q, nu: (fl.mass_matrix(r, q), fl.bias(r, quat_to_rotation(quat), q, nu))
        )
    )(quat, q, nu)
    perm = np.r_[3:6, 0:3, 6 : 6 + n]  # pin's v = ours[perm]
    worst_M = worst_h = 0.0
    for k in range(100):
        qp = np.concatenate([p[k], quat[k, 1:], quat[k, :1], q[k]])
        vp = nu[k][perm]
        M = pin.crba(model, data, qp)
        M = np.triu(M) + np.triu(M, 1).T
        nle = pin.nonLinearEffects(model, data, qp, vp)
        worst_M = max(worst_M, np.abs(np.asarray(H[k])[np.ix_(perm, perm)] - M).max())
        worst_h = max(worst_h, np.abs(np.asarray(h[k])[perm] - nle).max())
    assert worst_M < 1e-10 and worst_h < 1e-10, (worst_M, worst_h)


# --------------------------------------------------------------------------- MuJoCo
#: The MuJoCo check's run: thrusts (N) and joint torques (N m) held, RK4 at 1e-4 s, 2 s.
MUJOCO_DT, MUJOCO_STEPS = 1e-4, 20_000


def mujoco_open_loop(mujoco):
    """The MuJoCo side of the open-loop check (tests/test_free_scalar.py runs it too): the
    robot, the input ``u`` (the body wrench of the thrusts, then the joint torques), its
    initial :class:`~ara_jax.model.floating.FreeState`, and MuJoCo's data after the run."""
    r = robot(2, seed=5, payload=0.5)
    thrust = np.array([40.0, 35.0, 30.0, 28.0])
    tau = np.array([3.0, -1.0])
    model = mujoco.MjModel.from_xml_string(to_mjcf(r, QUAD, timestep=MUJOCO_DT, integrator="RK4"))
    data = mujoco.MjData(model)
    p0, v0 = np.array([0.1, -0.2, 1.0]), np.array([0.5, 0.1, -0.2])
    quat0 = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])
    w0, q0, dq0 = np.array([0.3, -0.5, 1.0]), np.array([0.4, -0.7]), np.array([0.5, -1.0])
    data.qpos[:] = np.concatenate([p0, quat0, q0])
    data.qvel[:] = np.concatenate([v0, w0, dq0])
    data.ctrl[:] = np.concatenate([thrust, tau])
    for _ in range(MUJOCO_STEPS):
        mujoco.mj_step(model, data)
    u = jnp.concatenate([QUAD.wrench(jnp.asarray(thrust)), jnp.asarray(tau)])
    x0 = fl.FreeState(*(jnp.asarray(a) for a in (p0, quat0, v0, w0, q0, dq0)))
    return r, u, x0, data


def assert_matches_mujoco(x, x0, data):
    """Our final state ``x`` against MuJoCo's ``data``: the body turned over and fell away, and
    position, rotation and joints agree to 1e-8 (joint rates to 1e-7)."""
    R_mj = np.asarray(quat_to_rotation(jnp.asarray(data.qpos[3:7])))
    assert np.abs(R_mj - np.eye(3)).max() > 1.0  # it turned over
    assert np.linalg.norm(data.qpos[:3] - np.asarray(x0.p)) > 5.0
    np.testing.assert_allclose(x.p, data.qpos[:3], atol=1e-8)
    np.testing.assert_allclose(quat_to_rotation(x.quat), R_mj, atol=1e-8)
    np.testing.assert_allclose(x.q, data.qpos[7:], atol=1e-8)
    np.testing.assert_allclose(x.dq, data.qvel[6:], atol=1e-7)


def test_open_loop_flight_equals_mujoco_free_joint():
    """The same robot in MuJoCo (free joint, hinges, site thrust actuators, no contacts),
    asymmetric thrusts and joint torques held for 2 s, RK4 at dt = 1e-4 on both sides: the
    body turns over and falls away, and position, rotation and joints agree to 1e-8."""
    r, u, x0, data = mujoco_open_loop(pytest.importorskip("mujoco"))

    @jax.jit
    def run(x):
        step = lambda x, _: (  # noqa: E731
            fl.rk4_step(lambda y: fl.accelerations(r, y, u), x, MUJOCO_DT),
            None,
        )
        return jax.lax.scan(step, x, None, length=MUJOCO_STEPS)[0]

    assert_matches_mujoco(run(x0), x0, data)


# --------------------------------------------------------------------------- conservation
def test_energy_and_momenta_conserved_without_gravity_and_the_attitude_stays_unit():
    """Gravity off, no input, no friction, the arm swinging and the body tumbling: over 10 s
    (1e5 steps of 1e-4 s) the energy and the linear and angular momenta about the system's
    centre of mass stay within 1e-9 of their start (relative), and the quaternion's norm
    within 1e-12 of 1."""
    r = robot(2, seed=7, g=0.0)
    x0 = fl.FreeState(
        p=jnp.asarray([0.0, 0.0, 1.0]),
        quat=quat_from_euler(jnp.asarray([0.2, -0.1, 0.4])),
        v=jnp.asarray([0.3, -0.1, 0.2]),
        w=jnp.asarray([0.4, -0.6, 0.9]),
        q=jnp.asarray([0.5, -0.8]),
        dq=jnp.asarray([2.0, -3.0]),
    )
    u = jnp.zeros(8)

    def invariants(x):
        R = quat_to_rotation(x.quat)
        nu = jnp.concatenate([x.w, R.T @ x.v, x.dq])
        lin, ang = fl.momentum(r, x.p, R, x.q, nu)
        c, _ = fl.centre_of_mass(r, x.p, R, x.q)
        return fl.kinetic_energy(r, x.q, nu), lin, ang - jnp.cross(c, lin), x.quat @ x.quat, x.q

    @jax.jit
    def run(x):
        def step(x, _):
            return fl.rk4_step(lambda y: fl.accelerations(r, y, u), x, 1e-4), None

        def hundred(x, _):  # the invariants every 100 steps (0.01 s)
            x = jax.lax.scan(step, x, None, length=100)[0]
            return x, invariants(x)

        return jax.lax.scan(hundred, x, None, length=1000)[1]

    E, lin, ang, norm2, q = run(x0)
    E0, lin0, ang0, _, _ = invariants(x0)
    assert float(jnp.ptp(q[:, 1])) > 2.0  # the arm swings (the elbow turns over)
    assert float(jnp.max(jnp.abs(E - E0))) < 1e-9 * float(E0)
    assert float(jnp.max(jnp.abs(lin - lin0))) < 1e-9 * float(jnp.linalg.norm(lin0))
    assert float(jnp.max(jnp.abs(ang - ang0))) < 1e-9 * float(jnp.linalg.norm(ang0))
    assert float(jnp.max(jnp.abs(jnp.sqrt(norm2) - 1.0))) < 1e-12


# --------------------------------------------------------------------------- flight control
def test_rotor_layouts_rank_and_allocation():
    """A quad or a hexa can make the thrust and the three moments (rank 4), and the
    least-squares allocation gives them back exactly; rotors on one line, or all turning the
    same way, cannot (rank 3)."""
    hexa_angles = np.arange(6) * np.pi / 3
    hexa = np.stack([0.4 * np.cos(hexa_angles), 0.4 * np.sin(hexa_angles), np.zeros(6)], 1)
    spin6 = np.array([1.0, -1, 1, -1, 1, -1])
    assert allocation_rank(QUAD.positions, QUAD.spin, QUAD.yaw_coefficient) == 4
    assert allocation_rank(hexa, spin6, 0.016) == 4
    line = np.array([[0.4, 0, 0], [0.2, 0, 0], [-0.2, 0, 0], [-0.4, 0, 0]])
    assert allocation_rank(line, QUAD.spin, 0.016) == 3
    assert allocation_rank(QUAD.positions, np.ones(4), 0.016) == 3
    wrench = jnp.asarray([90.0, 1.5, -2.0, 0.3])
    for rot in (QUAD, fl.Rotors(jnp.asarray(hexa), jnp.asarray(spin6), jnp.asarray(0.016))):
        thrust = Allocation.of(rot)(wrench[0], wrench[1:])
        np.testing.assert_allclose(allocation_matrix(rot) @ thrust, wrench, atol=1e-12)


def flying(compensation, amplitude=0.0, lag=0.02, keys=None):
    """The paper's Table 2 arm 0.15 m under an 8 kg quad (rotors 0.5 m out, 80 N each), held at
    a pose by a PD controller (amplitude 0) or following a sine about it, with a geometric
    flight controller at the set point [0, 0, 1] (its gains, or the configuration ``keys``
    given), built from its configuration (the path ``ara-jax simulate`` takes). Joint friction
    off: the paper's 25 N m Coulomb friction with the exact sign chatters at rest, which no
    fixed step resolves."""
    a = 0.5 / np.sqrt(2.0)
    cfg = resolve(
        nested(
            {
                "plant.model": "physical",
                "plant.mount": [0.0, 0.0, -0.15],
                "controller.kind": "pd",
                "reference.offset": [-0.5, 0.3],
                "reference.amplitude": [amplitude, 1.5 * amplitude],
                "initial.q": [-0.5, 0.3],
                "disturbance.coulomb": [0.0, 0.0],
                "base.motion": "free",
                "base.mass": 8.0,
                "base.inertia": [0.3, 0.3, 0.5],
                "rotors.positions": [[a, a, 0.0], [-a, a, 0.0], [-a, -a, 0.0], [a, -a, 0.0]],
                "rotors.thrust_max": 80.0,
                "rotors.time_constant": lag,
                "flight.position": [0.0, 0.0, 1.0],
                "flight.arm_compensation": compensation,
                **(keys or GEOMETRIC),
            }
        )
    )
    return build_free_scenario(cfg, jnp.float64)


#: The mass of the Table 2 arm's two links (kg).
TABLE2_LINKS = 2 * TABLE2["m"]
#: The geometric controller's gains for :func:`flying`'s robot (its mass m = 8 kg + the arm's
#: links): kx = 4 m N/m, kv = 1.4 m N s/m.
GEOMETRIC = {
    "flight.kx": 4.0 * (8.0 + TABLE2_LINKS),
    "flight.kv": 1.4 * (8.0 + TABLE2_LINKS),
    "flight.kR": 300.0,
    "flight.kW": 40.0,
}


FLY = jax.jit(simulate_free, static_argnums=(1, 2, 3))  # the hold (a 5th argument) is traced
METRICS = jax.jit(free_metrics, static_argnames=("settle_time", "tilt_bound", "position_bound"))


def _position_error(tr):
    return np.linalg.norm(np.asarray(tr.state.p) - np.array([0.0, 0.0, 1.0]), axis=1)


@pytest.mark.extended
@pytest.mark.free_base_flags
def test_geometric_controller_holds_the_set_point_with_the_arm_at_a_pose():
    """The arm still at a pose (its centre of mass 1.8 kg m out): with the arm's static moment
    or its whole reaction compensated, the body settles within 1 mm of its set point (rotor
    lag 20 ms); treated as an unknown disturbance, the arm's moment leaves a steady tilt and a
    position offset of centimetres."""
    err = {c: _position_error(FLY(flying(c), 1e-3, 8000, 100)) for c in ("static", "full")}
    for c in ("static", "full"):
        assert err[c][60:].max() < 1e-3, (c, err[c][60:].max())
    none = _position_error(FLY(flying("none"), 1e-3, 8000, 100))
    assert none[60:].min() > 0.05


@pytest.mark.extended
def test_sampled_flight_controller_holds_its_command_and_approaches_continuous():
    """flight.rate_hz: the command is renewed every hold_steps steps and held in between (a
    2.5 Hz controller's saved commands agree within each of its periods, exactly), and the
    sampled loop approaches the continuous one as the rate grows (250 Hz and 1 kHz, dt = 1 ms:
    the body's path within 1 mm, nearer at the higher rate). Every rate is one program (the
    hold is traced)."""
    sc = flying("static", 0.2)
    cont = FLY(sc, 1e-3, 8000, 100)
    slow = FLY(sc, 1e-3, 8000, 100, 400)  # saved every 100 steps, renewed every 400
    cmd = np.asarray(slow.thrust_cmd)[:20]
    for i in range(20):
        if i % 4:
            np.testing.assert_array_equal(cmd[i], cmd[4 * (i // 4)])
    assert np.abs(np.diff(cmd[::4], axis=0)).max() > 1e-3  # renewed at each sample
    gaps = []
    for hold in (4, 1):
        tr = FLY(sc, 1e-3, 8000, 100, hold)
        gaps.append(float(jnp.max(jnp.abs(tr.state.p - cont.state.p))))
    assert gaps[0] > gaps[1] and gaps[0] < 1e-3, gaps  # measured 5.7e-4 and 1.4e-4 m


@pytest.mark.extended
def test_full_compensation_drifts_less_while_the_arm_follows_its_reference():
    """The arm following a sine (0.2 and 0.3 rad at 0.5 Hz): the body's largest excursion after
    the first second is at least halved by the full compensation against none."""
    none = _position_error(FLY(flying("none", 0.2), 1e-3, 8000, 100))
    full = _position_error(FLY(flying("full", 0.2), 1e-3, 8000, 100))
    assert full[10:].max() < 0.5 * none[10:].max(), (full[10:].max(), none[10:].max())


#: A cascaded flight controller (flight.kind = "cascaded", PX4's structure) for the 8 kg quad
#: of :func:`flying`: the rate loop's small-signal stiffness and damping (rate_p att_p, rate_p)
#: the geometric gains' there (300 N m/rad, 40 N m s/rad); outer loops faster than PX4's
#: defaults, so that the velocity integral settles within the test's 10 s.
CASCADED = {
    "flight.kind": "cascaded",
    "flight.pos_p": 2.0,
    "flight.vel_p": 3.0,
    "flight.vel_i": 3.0,
    "flight.att_p": 7.5,
    "flight.rate_p": 40.0,
    "flight.rate_i": 40.0,
    "flight.rate_d": 0.4,
    "flight.rate_i_max": 20.0,
}


def _cascaded(compensation="none", **keys):
    return flying(compensation, keys={**CASCADED, **keys})


@pytest.mark.check
def test_cascaded_flight_at_known_states():
    """The cascade's equations at states whose command is known exactly (float64, 1e-9): at the
    set point, level and still, the rotors give the weight and no moment (the hover
    feed-forward); rolled by phi, the rate set point is -att_p 2 sin(phi/2) (the quaternion
    error's vector part) and the roll moment rate_p times it; a far set point at the horizontal
    speed limit already, the hover again (the speed limited, then reached); a far set point
    from rest, the thrust tilted to tilt_max exactly (its magnitude the weight / cos 45 deg)."""
    sc = _cascaded()
    fl_ = sc.flight
    A = np.asarray(allocation_matrix(sc.rotors))
    weight = float(fl_.mass * fl_.g)
    tau = jnp.zeros(2)

    def wrench(p=(0.0, 0.0, 1.0), v=(0.0, 0.0, 0.0), roll=0.0):
        x = sc.x0._replace(
            p=jnp.asarray(p),
            v=jnp.asarray(v),
            quat=jnp.asarray(quat_exp(jnp.asarray([roll, 0, 0]))),
        )
        return A @ np.asarray(fl_(0.0, x, tau))

    np.testing.assert_allclose(wrench(), [weight, 0, 0, 0], atol=1e-9)
    phi = 0.1
    w_sp = -7.5 * 2.0 * np.sin(phi / 2.0)
    np.testing.assert_allclose(wrench(roll=phi), [weight, 40.0 * w_sp, 0, 0], atol=1e-9)
    np.testing.assert_allclose(
        wrench(p=(100.0, 0, 1.0), v=(-12.0, 0, 0)), [weight, 0, 0, 0], atol=1e-9
    )
    f, M = wrench(p=(100.0, 0, 1.0))[0], wrench(p=(100.0, 0, 1.0))[1:]
    assert f == pytest.approx(weight * np.sqrt(2.0), rel=1e-12)
    assert abs(M[1]) > 1.0  # it pitches toward the set point
    # Reverse mode through the cascade: d(roll moment)/d(att_p[0]) = -rate_p 2 sin(phi/2).
    x = sc.x0._replace(quat=jnp.asarray(quat_exp(jnp.asarray([phi, 0.0, 0.0]))))

    def roll_moment(att_p):
        f2 = eqx.tree_at(lambda m: m.att_p, fl_, att_p)
        return jnp.asarray(A[1]) @ f2(0.0, x, tau)

    g = jax.grad(roll_moment)(fl_.att_p)
    np.testing.assert_allclose(g, [-40.0 * 2.0 * np.sin(phi / 2.0), 0.0, 0.0], atol=1e-9)


@pytest.mark.check
def test_cascaded_flight_in_the_configuration_tuned_json_and_px4_names():
    """The kind from its declaration alone: its log-tuned gains are tune.params keys, its gains
    round-trip through tuned.json's flight block (a zero D gain accepted, a negative one named),
    a derivative filter too fast for flight.rate_hz is one problem naming the key, and PX4's
    parameters are ours converted (the rate gains over the axis's largest torque)."""
    from ara_jax.config.gains import apply_gains, gains_from_config, validate_gains
    from ara_jax.config.tune_spec import PARAM_KEYS
    from ara_jax.control.cascaded import PX4_NAMES, axis_torque_max, px4_parameters

    assert {"flight.pos_p", "flight.vel_i", "flight.att_p", "flight.rate_p"} <= set(PARAM_KEYS)
    assert "flight.vel_d" not in PARAM_KEYS  # a gain that may be 0 is not tuned by its log
    flat = {"base.preset": "heavy", "flight.kind": "cascaded", "flight.rate_hz": 250.0}
    raw = nested(flat)
    cfg = resolve(raw)
    doc = gains_from_config(cfg)
    assert doc["flight"]["kind"] == "cascaded" and doc["flight"]["vel_d"] == [0.2, 0.2, 0.0]
    validate_gains(doc)
    again = resolve(apply_gains(raw, {**doc, "flight": {**doc["flight"], "rate_p": [9.0] * 3}}))
    assert again["flight.rate_p"].tolist() == [9.0] * 3
    bad = {**doc, "flight": {**doc["flight"], "rate_d": [1.0, -1.0, 0.0]}}
    with pytest.raises(ConfigError, match=r"flight\.rate_d: expected values >= 0"):
        validate_gains(bad)
    fast = nested({**flat, "flight.rate_d_filter_hz": 100.0})
    with pytest.raises(ConfigError) as e:
        resolve(fast)
    assert len(e.value.problems) == 1 and e.value.problems[0].startswith(
        "flight.rate_d_filter_hz: expected below flight.rate_hz/pi (79.58 Hz)"
    )
    tmax = axis_torque_max(cfg["rotors.positions"], cfg["rotors.spin"], 0.016, 55.0)
    assert tmax[0] == pytest.approx(tmax[1]) and tmax[0] == pytest.approx(
        55.0 * 1.2 * (2 * np.sin(np.pi / 8) + 2 * np.sin(3 * np.pi / 8)), rel=1e-12
    )  # the four rotors on the +y side at full thrust
    px4 = px4_parameters(doc["flight"], tmax, 0.4)
    assert px4["MC_ROLLRATE_P"] == pytest.approx(200.0 / tmax[0], rel=1e-12)
    assert px4["MPC_XY_VEL_P_ACC"] == 1.8 and px4["MPC_Z_VEL_P_ACC"] == 4.0
    assert px4["MPC_THR_HOVER"] == 0.4 and set(PX4_NAMES) <= set(doc["flight"]) | {
        "vel_max_xy", "vel_max_up", "vel_max_down", "tilt_max", "thrust_min", "rate_max",
        "rate_i_max", "vel_d_filter_hz", "rate_d_filter_hz",
    }  # fmt: skip


@pytest.mark.extended
@pytest.mark.free_base_flags
def test_cascaded_flight_integrals_remove_a_steady_wind_offset():
    """A steady 8 N wind along x: the geometric controller (a PD with the weight fed forward)
    holds the body 8 N / kx = 0.20 m downwind, the cascaded one's velocity integral brings it
    back (within 5 mm over the last second of 8 s), sampled at 250 Hz (its integrals and
    filters stepped once a sample) or continuous; the two agree within 5 mm."""
    wind = {"wind.force": [8.0, 0.0, 0.0]}
    # The program of the geometric tests above: loaded from the cache, not compiled.
    geo = FLY(flying("static", keys={**wind, **GEOMETRIC}), 1e-3, 8000, 100)
    offset = np.asarray(geo.state.p)[-10:, 0].mean()
    assert offset == pytest.approx(8.0 / GEOMETRIC["flight.kx"], rel=0.05)
    sampled = FLY(_cascaded("static", **wind), 1e-3, 8000, 100, 4)
    cont = FLY(_cascaded("static", **wind), 1e-3, 8000, 100)
    for tr in (sampled, cont):
        err = _position_error(tr)
        assert np.all(np.isfinite(err)) and err[-10:].max() < 5e-3, err[-10:].max()
        assert err.max() < offset  # the integral acts before the P-D's offset is reached
    assert float(jnp.max(jnp.abs(sampled.state.p - cont.state.p))) < 5e-3


def test_hover_wrench_is_the_rate_of_change_of_momentum():
    """Holding the body still while the arm follows its reference: the body force and moment
    of the coupled inverse dynamics equal the rate of change of the system's linear and angular
    momentum (from the kinetic energy) less gravity's share, at 7 instants; and each rotor's
    reference thrust adds up to the vertical force."""
    cfg, sc, _ = make(
        {"plant.model": "physical", "plant.mount": [0.0, 0.0, -0.15], "plant.payload_mass": 2.0}
    )
    body = fl.FreeBody(jnp.asarray(16.0), jnp.diag(jnp.asarray([0.3, 0.3, 0.5])), jnp.zeros(3))
    robot = free_flyer(sc.plant, body)
    I3, p0 = jnp.eye(3), jnp.zeros(3)
    e3 = jnp.asarray([0.0, 0.0, 1.0])

    def momenta(t):
        ref = sc.reference(t)
        nu = jnp.concatenate([jnp.zeros(6), ref.dqd])
        return fl.momentum(robot, p0, I3, ref.qd, nu)

    @jax.jit
    def both(t):
        ref = sc.reference(t)
        u = hover_wrench(robot, ref.qd, ref.dqd, ref.ddqd)
        (_, _), (dlin, dang) = jax.jvp(momenta, (t,), (jnp.ones_like(t),))
        c, m = fl.centre_of_mass(robot, p0, I3, ref.qd)
        return u, dlin + m * robot.g * e3, dang + m * robot.g * jnp.cross(c, e3)

    for t in np.linspace(0.1, 1.9, 7):
        u, force, moment = both(jnp.asarray(t))
        np.testing.assert_allclose(u[3:6], force, atol=1e-10)
        np.testing.assert_allclose(u[0:3], moment, atol=1e-10)
    a = 1.2
    ang = np.arange(8) * np.pi / 4 + np.pi / 8
    rotors = fl.Rotors(
        jnp.asarray(np.stack([a * np.cos(ang), a * np.sin(ang), np.zeros(8)], 1)),
        jnp.asarray([1.0, -1.0] * 4),
        jnp.asarray(0.016),
    )
    t = jnp.linspace(0.0, 2.0, 21)
    T, total = jax.jit(
        lambda t: (reference_thrust(robot, rotors, sc.reference, t), jax.vmap(both)(t)[0][:, 5])
    )(t)
    np.testing.assert_allclose(T.sum(axis=1), total, rtol=1e-12)


def test_free_metrics_against_the_papers_kinematics():
    """The run's metrics from the saved samples: the end effector by the paper's own Eqs. 8-10
    (ara_jax.model.kinematics, Euler angles from the quaternion) gives the same errors; rotors
    whose limit is below their hover share saturate, and only they."""
    sc = flying("static")
    tr = FLY(sc, 1e-3, 3000, 100)
    m = METRICS(tr, sc, settle_time=1.0)

    @jax.jit
    def by_eq10(tr):
        euler = jax.vmap(euler_from_quat)(tr.state.quat)
        ee = jax.vmap(
            lambda p, e, q: kin.to_earth(
                p, e, sc.robot.chain.mount, kin.link_end_positions(sc.robot.chain.l, q)[1]
            )
        )(tr.state.p, euler, tr.state.q)
        qd = jax.vmap(lambda t: sc.reference(t).qd)(tr.t)
        level = jnp.zeros(3)
        ee_ref = jax.vmap(
            lambda q: kin.to_earth(
                jnp.asarray([0.0, 0.0, 1.0]),
                level,
                sc.robot.chain.mount,
                kin.link_end_positions(sc.robot.chain.l, q)[1],
            )
        )(qd)
        return ee, ee_ref

    ee, ee_ref = by_eq10(tr)
    e = np.linalg.norm(np.asarray(ee - ee_ref), axis=1)
    settled = np.asarray(tr.t) >= 1.0
    np.testing.assert_allclose(m["ee_error_max"], e.max(), rtol=1e-12)
    np.testing.assert_allclose(
        m["ee_error_rms_settled"], np.sqrt(np.mean(e[settled] ** 2)), rtol=1e-12
    )
    assert float(m["ee_error_max"]) > 0.01  # the PD arm sags under gravity: a real error
    assert float(m["rotor_saturation_fraction"]) == 0.0 and float(m["diverged"]) == 0.0
    np.testing.assert_allclose(m["thrust_max_used"], np.asarray(tr.thrust).max())
    # Two of the four rotors carry the arm's side (about 37 N each): a 30 N limit saturates
    # them for the whole run, the other two never; the body then leaves its set point.
    low = eqx.tree_at(lambda s: s.thrust_max, sc, jnp.full(4, 30.0))
    m_low = METRICS(FLY(low, 1e-3, 3000, 100), low, position_bound=0.5)
    assert 0.45 <= float(m_low["rotor_saturation_fraction"]) <= 0.55
    assert float(m_low["thrust_max_used"]) <= 30.0 + 1e-9
    assert float(m_low["diverged"]) == 1.0


@pytest.mark.extended
@pytest.mark.free_base_flags
def test_sampled_arm_controller_on_the_free_base_holds_its_torque_and_its_slew_limit():
    """controller.control_rate_hz on a free base: the loop approaches the continuous arm
    controller as the rate grows (250 Hz and 1 kHz, dt = 1 ms: the joint angles nearer at the
    higher rate; every rate one program, the hold traced; at 100 Hz this PD arm loses joint 2,
    as it does on a prescribed base); a 250 Hz controller's torque is renewed every 4 steps and
    held in between (the torques saved at every step agree within each period, exactly), and
    with actuator.rate_max it moves at most rate_max Tc from one sample to the next."""
    import equinox as eqx

    from ara_jax.sim.hardware import Actuator

    sc = flying("full", 0.2)
    cont = FLY(sc, 1e-3, 8000, 100)
    gaps = [float(jnp.max(jnp.abs(FLY(sc, 1e-3, 8000, 100, None, h).state.q - cont.state.q)))
            for h in (4, 1)]  # fmt: skip
    assert gaps[0] > gaps[1] and gaps[0] < 2e-2, gaps
    rate = 300.0  # N m/s: 1.2 N m a 4 ms sample
    act = Actuator(tau_max=jnp.asarray([200.0, 115.0]), rate_max=jnp.asarray([rate, rate]))
    limited = eqx.tree_at(lambda s: s.actuator, sc, act, is_leaf=lambda x: x is None)
    tr = FLY(limited, 1e-3, 1000, 1, None, 4)  # saved at every step, renewed every 4
    assert bool(jnp.all(jnp.isfinite(tr.state.p)))
    tau = np.asarray(tr.tau)
    for i in range(len(tau)):
        if i % 4:
            np.testing.assert_array_equal(tau[i], tau[4 * (i // 4)])
    du = np.abs(np.diff(tau[::4], axis=0))
    assert du.max() <= rate * 4e-3 * (1 + 1e-12) and du.max() > 0.5 * rate * 4e-3, du.max()


@pytest.mark.extended
@pytest.mark.free_base_flags
def test_sensor_on_the_free_base_reads_the_arm_at_its_samples():
    """A [sensor] on a free base (the arm's controller sampled at 1 kHz, dt = 1 ms): encoder
    noise of 1e-4 rad and the velocity from filtered differences (200 Hz). The same seed gives
    the same run bit for bit and another seed another; the noise moves the joint angles by
    little (within 5 mrad of a noise-free sensor's), and without noise the difference
    estimate keeps the loop near the true-state sampled loop (within 5 mrad). Seeds and noise
    are values of one program."""
    import equinox as eqx

    from ara_jax.sim.hardware import Sensor

    sc = flying("full", 0.2)
    true = FLY(sc, 1e-3, 4000, 100, None, 1)

    def with_sensor(noise, seed):
        s = Sensor(
            q_noise_std=jnp.asarray([noise, noise]), q_resolution=jnp.zeros(2),
            dq_noise_std=jnp.zeros(2), dq_filter_hz=jnp.asarray([200.0, 200.0]),
            seed=jnp.asarray(float(seed)), dq_estimate="difference",
        )  # fmt: skip
        return FLY(eqx.tree_at(lambda x: x.sensor, sc, s, is_leaf=lambda x: x is None),
                   1e-3, 4000, 100, None, 1)  # fmt: skip

    a, b, c = with_sensor(1e-4, 1), with_sensor(1e-4, 1), with_sensor(1e-4, 2)
    clean = with_sensor(0.0, 1)
    assert np.array_equal(np.asarray(a.state.q), np.asarray(b.state.q))
    assert not np.array_equal(np.asarray(a.state.q), np.asarray(c.state.q))
    assert bool(jnp.all(jnp.isfinite(a.state.p)))
    noisy_gap = float(jnp.max(jnp.abs(a.state.q - clean.state.q)))
    clean_gap = float(jnp.max(jnp.abs(clean.state.q - true.state.q)))
    assert 0 < noisy_gap < 5e-3 and 0 < clean_gap < 5e-3, (noisy_gap, clean_gap)


@pytest.mark.extended
def test_a_payload_step_changes_the_plant_at_its_time_and_not_before():
    """``[payload_step]``: 0.5 kg at the tip becomes 2.0 kg at t = 0.5 s, open-loop flight (the
    rotors' thrust held; the arm's PD holding it). Against the same run without the step:
    identical before the step (1e-12). And Newton's law for the whole robot's centre of mass,
    its vertical acceleration (second differences of the saved heights, 1 ms apart) equal to
    the rotors' vertical thrust over the mass less g: with 18.5 kg before the step and 20 kg
    after it, to 1e-4 m/s^2 (measured 4e-6 and 8e-6), where the mass before the step would
    be 0.6 m/s^2 off after it."""
    from ara_jax.sim.free_flight import free_outcome
    from ara_jax.sim.simulate import SimSettings

    flat = {"plant.model": "physical", "plant.mount": [0.0, 0.0, -0.15],
            "plant.payload_mass": 0.5, "controller.kind": "pd",
            "disturbance.coulomb": [0.0, 0.0], "base.motion": "free", "flight.kind": "open_loop",
            "sim.precision": "float64"}  # fmt: skip
    settings = SimSettings(t_final=0.6, dt=1e-3, save_dt=1e-3, settle_time=0.1, precision="float64")
    run = jax.jit(lambda s: free_outcome(s, settings)[1])
    plain = build_free_scenario(resolve(nested(flat)), jnp.float64)
    stepped = build_free_scenario(
        resolve(nested({**flat, "payload_step.time": 0.5, "payload_step.mass": 2.0,
                        "sim.t_final": 1.0, "sim.settle_time": 0.1})), jnp.float64,
    )  # fmt: skip
    assert not stepped.shared_model and plain.shared_model
    a, b = run(plain), run(stepped)
    t = np.asarray(b.t)
    before = t < 0.5 - 1e-9
    for f in ("p", "quat", "q"):
        x, y = np.asarray(getattr(a.state, f)), np.asarray(getattr(b.state, f))
        np.testing.assert_allclose(y[before], x[before], atol=1e-12, err_msg=f)

    R = jax.vmap(quat_to_rotation)(b.state.quat)
    lift = np.asarray(b.thrust).sum(axis=1) * np.asarray(R)[:, 2, 2]  # N, vertical
    g = float(stepped.robot.g)

    def com_accel(payload):
        robot = eqx.tree_at(lambda r: r.chain.payload_mass, stepped.robot, jnp.asarray(payload))
        at = lambda p, R, q: fl.centre_of_mass(robot, p, R, q)[0]  # noqa: E731
        z = np.asarray(jax.vmap(at)(b.state.p, R, b.state.q))[:, 2]
        return (z[2:] - 2.0 * z[1:-1] + z[:-2]) / 1e-6, float(fl.total_mass(robot))

    for payload, span in ((0.5, slice(10, 495)), (2.0, slice(505, 598))):
        acc, mass = com_accel(payload)
        got, newton = acc[span.start - 1 : span.stop - 1], lift[span] / mass - g
        np.testing.assert_allclose(got, newton, atol=1e-4, err_msg=f"{payload} kg")
    light = lift[505:598] / (float(fl.total_mass(plain.robot))) - g
    assert np.abs(com_accel(2.0)[0][504:597] - light).min() > 0.3
