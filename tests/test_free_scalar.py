"""The whole robot's step on scalars (ara_jax.model.floating_scalar, docs/free_flight.md §8)
against the array route it replaces in the loop, against MuJoCo, and under vmap and jvp;
float64 throughout."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_free_flight import (
    MUJOCO_DT,
    MUJOCO_STEPS,
    assert_matches_mujoco,
    flying,
    mujoco_open_loop,
    random_states,
    robot,
)

from ara_jax.model import floating as fl
from ara_jax.model import floating_scalar as fs
from ara_jax.model import scalars as sm


def _tuple(a):
    return tuple(a[i] for i in range(a.shape[0]))


def _state(p, quat, q, nu):
    return fl.FreeState(
        jnp.asarray(p), jnp.asarray(quat), jnp.asarray(nu[3:6]), jnp.asarray(nu[0:3]),
        jnp.asarray(q), jnp.asarray(nu[6:]),
    )  # fmt: skip


@pytest.mark.check
def test_the_algebra_folds_literals_and_keeps_values():
    """A product with a literal 0 is the literal 0 (no work), with 1 its other factor."""
    x = jnp.asarray(2.5)
    assert sm.mul(0.0, x) == 0.0 and sm.is_literal(sm.mul(x, 0.0))
    assert sm.mul(1.0, x) is x and sm.add(0.0, x) is x and sm.sub(x, 0.0) is x
    assert float(sm.mul(-1.0, x)) == -2.5
    assert sm.cross((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)) == (0.0, 0.0, 1.0)


@pytest.mark.parametrize("n", [2, 3])
def test_scalar_route_equals_the_array_route(n):
    """H, h (with and without a tip wrench), the accelerations and the first moment at 50
    random states of an n-link robot with full inertias: the same to a few roundings."""
    r = robot(n, seed=40 + n)
    p, quat, q, nu = random_states(np.random.default_rng(50 + n), n, 50)
    u = np.random.default_rng(60 + n).normal(size=(50, 6 + n)) * 20.0
    wrench = jnp.asarray([3.0, -2.0, 5.0, 0.4, -0.3, 0.2])

    def both(p, quat, q, nu, u):
        x = _state(p, quat, q, nu)
        at = fl.terms(r, x)
        h_tip = fl.terms(r, x, wrench).h
        acc = fl.accelerations(r, x, u)
        sf, xs = fs.unpack(r), fs.unpack_state(x)
        ts = fs.terms(sf, xs)
        hs_tip = fs.terms(sf, xs, _tuple(wrench)).h
        accs = fs.accelerations(sf, xs, _tuple(u))
        first = fs.first_moment(sf, ts.frames)
        stack = lambda t: jnp.stack([sm.to_value(e, x.v[0]) for e in t])  # noqa: E731
        return (
            (at.H, jnp.stack([stack(row) for row in ts.H])),
            (at.h, stack(ts.h)),
            (h_tip, stack(hs_tip)),
            (jnp.concatenate(acc), jnp.concatenate([stack(a) for a in accs])),
            (fl.first_moment(r, x.q), stack(first)),
        )

    pairs = jax.jit(jax.vmap(both))(p, quat, q, nu, u)
    for name, (a, b) in zip(("H", "h", "h with tip wrench", "accelerations", "first"), pairs):
        scale = float(jnp.abs(a).max())
        assert float(jnp.abs(a - b).max()) < 1e-12 * scale, name


@pytest.mark.parametrize("compensation", ["none", "static", "full"])
def test_scalar_flight_controller_equals_the_array_one(compensation):
    """The geometric controller's thrusts on scalars and on arrays at 20 random states of the
    flying robot, with a random arm torque: the same to a few roundings."""
    sc = flying(compensation)
    rng = np.random.default_rng(7)
    p, quat, q, nu = random_states(rng, 2, 20)
    tau = rng.normal(size=(20, 2)) * 5.0

    def both(p, quat, q, nu, tau):
        x = _state(p + np.asarray([0.0, 0.0, 1.0]), quat, q * 0.3, nu * 0.2)
        arr = sc.flight(0.0, x, tau)
        xs = fs.unpack_state(x)
        at = fs.terms(fs.unpack(sc.robot), xs)
        scal = sc.flight.scalar_call(0.0, xs, _tuple(tau), at)
        alone = sc.flight.scalar_call(0.0, xs, _tuple(tau))  # its own model's terms
        return arr, jnp.stack(scal), jnp.stack(alone)

    arr, scal, alone = jax.jit(jax.vmap(both))(p, quat, q, nu, tau)
    scale = float(jnp.abs(arr).max())
    assert float(jnp.abs(arr - scal).max()) < 1e-11 * scale
    assert float(jnp.abs(arr - alone).max()) < 1e-11 * scale


def test_scalar_step_equals_mujoco_free_joint():
    """The MuJoCo check of tests/test_free_flight.py with the scalar step: asymmetric thrusts
    and joint torques held for 2 s, RK4 at 1e-4 s on both sides, agreeing to 1e-8."""
    r, u, x0, data = mujoco_open_loop(pytest.importorskip("mujoco"))
    u = _tuple(u)

    @jax.jit
    def run(x):
        sf = fs.unpack(r)
        field = lambda y, z, c: (fs.accelerations(sf, y, u), ())  # noqa: E731
        step = lambda x, _: (fs.rk4_step(field, x, (), MUJOCO_DT)[0], None)  # noqa: E731
        state = jax.lax.scan(step, fs.unpack_state(x), None, length=MUJOCO_STEPS)[0]
        return fs.pack_state(state, x)

    assert_matches_mujoco(run(x0), x0, data)


@pytest.mark.extended
def test_scalar_step_equals_the_array_step_and_its_tangent_the_finite_difference():
    """200 steps of the scalar and the array RK4 from one state agree to 1e-12; the tangent
    of the final state along the payload mass (jax.jvp through the scalar step) equals the
    central difference to 1e-6 relative; vmap over three payloads equals three runs."""
    r = robot(2, seed=9, payload=0.6)
    u = jnp.asarray([0.3, -0.2, 0.1, 0.0, 0.0, 95.0, 2.0, -1.0])
    x0 = fl.FreeState(
        *(jnp.asarray(a, float) for a in ([0, 0, 1], [1, 0, 0, 0], [0.2, 0, 0], [0.1, 0.3, -0.2],
                                          [0.4, -0.6], [0.5, 0.2]))
    )  # fmt: skip

    def scalar_run(m):
        rr = eqx.tree_at(lambda a: a.chain.payload_mass, r, m)
        sf = fs.unpack(rr)
        field = lambda y, z, c: (fs.accelerations(sf, y, _tuple(u)), ())  # noqa: E731
        step = lambda x, _: (fs.rk4_step(field, x, (), 1e-3)[0], None)  # noqa: E731
        xs = jax.lax.scan(step, fs.unpack_state(x0), None, length=200)[0]
        return jnp.concatenate(fs.pack_state(xs, x0)), rr

    def array_run(rr):
        step = lambda x, _: (fl.rk4_step(lambda y: fl.accelerations(rr, y, u), x, 1e-3), None)  # noqa: E731
        return jnp.concatenate(jax.lax.scan(step, x0, None, length=200)[0])

    m0 = jnp.asarray(0.6)
    got, rr = jax.jit(scalar_run)(m0)
    np.testing.assert_allclose(got, jax.jit(array_run)(rr), atol=1e-12)
    f = jax.jit(lambda m: scalar_run(m)[0])
    _, tangent = jax.jvp(f, (m0,), (jnp.asarray(1.0),))
    eps = 1e-5
    fd = (f(m0 + eps) - f(m0 - eps)) / (2 * eps)
    assert float(jnp.abs(tangent).max()) > 1e-3  # the payload moves the robot
    np.testing.assert_allclose(tangent, fd, rtol=1e-6, atol=1e-8)
    ms = jnp.asarray([0.2, 0.6, 1.1])
    batched = jax.jit(jax.vmap(f))(ms)
    for k in range(3):
        np.testing.assert_allclose(batched[k], f(ms[k]), atol=1e-12)


@pytest.mark.check
def test_vectorised_sincos_is_within_two_roundings_in_float64():
    """The free step's float64 sine and cosine (a reduction and two polynomials) against the C
    library's, over |x| < 1e5 rad and densely near 0: within 2 roundings of its value; its
    derivative is the cosine and minus the sine."""
    from ara_jax.model.trig import sincos_vectorised

    x = np.concatenate([np.linspace(-1e5, 1e5, 100_001), np.linspace(-7.0, 7.0, 100_001)])
    s, c = jax.jit(sincos_vectorised)(jnp.asarray(x))
    for got, ref in ((s, np.sin(x)), (c, np.cos(x))):
        err = np.abs(np.asarray(got) - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))
        assert err.max() <= 2.0, err.max()
    ds, dc = jax.jvp(sincos_vectorised, (jnp.asarray(0.7),), (jnp.asarray(1.0),))[1]
    assert abs(float(ds) - np.cos(0.7)) < 1e-15 and abs(float(dc) + np.sin(0.7)) < 1e-15


def _spinning_run(solver, h, T=0.4, compensated=False, dtype=jnp.float64):
    """The 2-link robot of the tests above tumbling under held thrusts and torques (body rates
    near 1 rad/s, so the attitude's group matters), ``T`` s at step ``h`` with ``solver``: the
    final state (concatenated, float64)."""
    from ara_jax.sim.solvers import ManifoldRK

    r = robot(2, seed=9, payload=0.6)
    u = jnp.asarray([0.3, -0.2, 0.1, 0.0, 0.0, 95.0, 2.0, -1.0], dtype)
    x0 = fl.FreeState(
        *(jnp.asarray(a, dtype) for a in ([0, 0, 1], [1, 0, 0, 0], [0.2, 0, 0], [0.9, 0.6, -0.7],
                                          [0.4, -0.6], [0.5, 0.2]))
    )  # fmt: skip
    r = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype) if eqx.is_inexact_array(a) else a, r)
    assert isinstance(solver, ManifoldRK)

    def run(x0):
        sf = fs.unpack(r)
        field = lambda y, z, c: (fs.accelerations(sf, y, _tuple(u)), ())  # noqa: E731
        hh = jnp.asarray(h, dtype)
        if compensated:
            lo0 = solver.zero_lo(fs.unpack_state(x0), ())

            def step(c, _):
                x, lo = c
                x, _, lo = solver.compensated_step(field, x, (), hh, lo)
                return (x, lo), None

            xs = jax.lax.scan(step, (fs.unpack_state(x0), lo0), None, length=round(T / h))[0][0]
        else:
            step = lambda x, _: (solver.step(field, x, (), hh)[0], None)  # noqa: E731
            xs = jax.lax.scan(step, fs.unpack_state(x0), None, length=round(T / h))[0]
        return jnp.concatenate(fs.pack_state(xs, x0))

    return np.asarray(jax.jit(run)(x0), np.float64)


@pytest.mark.extended
@pytest.mark.parametrize("name", ["euler", "heun", "rk4"])
def test_each_manifold_step_converges_at_its_order(name):
    """Each manifold Runge-Kutta step of ``sim.solver`` (sim/solvers.py::MANIFOLD) on a tumbling
    robot: halving the step divides its error against a fine RK4 reference by 2^order (the
    measured order within 0.35 of the declared one), and the quaternion stays unit."""
    from ara_jax.sim.solvers import MANIFOLD

    solver = MANIFOLD[name]
    ref = _spinning_run(MANIFOLD["rk4"], 1e-3 / 16)
    h = {"euler": 1e-3, "heun": 4e-3, "rk4": 2e-2}[name]  # steps whose error sits far above
    errs = [np.abs(_spinning_run(solver, hh) - ref).max() for hh in (h, h / 2)]  # rounding
    measured = np.log2(errs[0] / errs[1])
    assert abs(measured - solver.order) < 0.35, (name, errs, measured)
    final = _spinning_run(solver, h / 2)
    assert abs(np.linalg.norm(final[3:7]) - 1.0) < 1e-12


@pytest.mark.extended
def test_the_compensated_manifold_step_keeps_float32_near_float64():
    """20,000 RK4 steps of 1e-4 s of the tumbling robot in float32 against float64: with the
    vector states accumulated by two-sum (``sim.precision = "compensated"`` on a free base) the
    body rates and the joints stay 20x closer to float64's than plain float32's (measured
    about 100x: 6.8e-6 against 6.6e-4 rad/s, 8e-7 against 1e-4 rad, 3e-6 against 9.7e-4
    rad/s). The attitude is composed, not summed, and keeps float32's rounding; the position
    and velocity follow it (the thrust turns with the body) and gain nothing here."""
    from ara_jax.sim.solvers import MANIFOLD

    rk4, h, T = MANIFOLD["rk4"], 1e-4, 2.0
    ref = _spinning_run(rk4, h, T)
    plain = np.abs(_spinning_run(rk4, h, T, dtype=jnp.float32) - ref)
    comp = np.abs(_spinning_run(rk4, h, T, compensated=True, dtype=jnp.float32) - ref)
    for name, part in (("w", slice(10, 13)), ("q", slice(13, 15)), ("dq", slice(15, 17))):
        assert comp[part].max() * 20 < plain[part].max(), (name, comp[part], plain[part])
