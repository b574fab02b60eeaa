"""Controllers and the closed loop on diffrax (issue: controllers and the closed loop)."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SIM, THREE_NODES, make

from ara_jax.control import Reference
from ara_jax.sim import simulate, simulate_diffeqsolve
from ara_jax.sim.closed_loop import LoopState, vector_field


def _t0_terms():
    q = np.array([0.1, 0.11])
    qd, dqd = np.zeros(2), np.array([0.2 * np.pi, 0.3 * np.pi])
    e, de = qd - q, dqd
    mu = 3.0
    r = de + mu * e
    return q, r, dqd + mu * e, mu * de


def test_robust_torque_at_t0_by_hand():
    """Case 7.1 at t = 0: tau = M_c ddq_r + G_c + K sgn(r) + Kp r (C_c dq_r = 0 at rest)."""
    cfg, sc, _ = make(
        {"plant.model": "physical", "plant.preset": "table2", "controller.kind": "robust"}
    )
    q, r, dq_r, ddq_r = _t0_terms()
    # Table 2 by hand: Izz = 1/12 (1 + 0.04); p1 = Izz + 0.25 + 1, p2 = Izz + 0.25, p3 = 0.5.
    izz = (1.0 + 0.04) / 12.0
    p1, p2, p3, p4, p5 = izz + 1.25, izz + 0.25, 0.5, 1.5, 0.5
    c2 = np.cos(q[1])
    M = 0.9 * np.array([[p1 + p2 + 2 * p3 * c2, p2 + p3 * c2], [p2 + p3 * c2, p2]])
    G = (
        0.9
        * 9.81
        * np.array([p4 * np.cos(q[0]) + p5 * np.cos(q[0] + q[1]), p5 * np.cos(q[0] + q[1])])
    )
    tau_hand = M @ ddq_r + G + 20.0 * np.sign(r) + 90.0 * r
    ctrl = sc.controller
    ref = sc.reference(0.0)
    tau, dstate = ctrl(0.0, sc.q0, sc.dq0, ref, ctrl.init(jnp.float64))
    np.testing.assert_allclose(tau, tau_hand, rtol=1e-12)
    np.testing.assert_allclose(dstate.z, r, rtol=1e-12)


def test_adaptive_torque_at_t0_by_hand():
    """Case 7.2 at t = 0, W = 0 and integral 0: tau = Kp r + K sgn(r)."""
    _, sc, _ = make()
    q, r, dq_r, ddq_r = _t0_terms()
    ctrl = sc.controller
    state = ctrl.init(jnp.float64)
    tau, dstate = ctrl(0.0, sc.q0, sc.dq0, sc.reference(0.0), state)
    np.testing.assert_allclose(tau, 90.0 * r + 20.0 * np.sign(r), rtol=1e-12)
    # Adaptation at t = 0 (Eqs. 45-47), node n: xi_n = exp(-|x - c_n|^2 / (2 * 14^2)).
    c = np.array([-1.3, -1.2, -0.6, 0.0, 0.6, 1.1, 1.6])
    xi_q = np.exp(-((q[0] - c) ** 2 + (q[1] - c) ** 2) / (2 * 14.0**2))
    np.testing.assert_allclose(dstate.W.W_G[1], 7.0 * xi_q * r[1], rtol=1e-12)
    np.testing.assert_allclose(dstate.W.W_M[0, 1], 6.0 * xi_q * ddq_r[1] * r[0], rtol=1e-12)
    xi_c = np.exp(-((q[0] - c) ** 2 + (q[1] - c) ** 2 + 2 * c**2) / (2 * 14.0**2))
    np.testing.assert_allclose(dstate.W.W_C[1, 0], 13.0 * xi_c * dq_r[0] * r[1], rtol=1e-12)


def test_reference_derivatives_exact():
    _, sc, _ = make({"reference.phase": [0.3, -1.0], "reference.offset": [0.1, 0.0]})
    ref = sc.reference
    t = jnp.asarray(0.37)
    dq = jax.jacfwd(lambda s: ref(s).qd)(t)
    ddq = jax.jacfwd(jax.jacfwd(lambda s: ref(s).qd))(t)
    np.testing.assert_allclose(ref(t).dqd, dq, rtol=1e-12)
    np.testing.assert_allclose(ref(t).ddqd, ddq, rtol=1e-12)


def test_every_controller_runs_and_the_papers_beat_the_baselines():
    err = {}
    for kind in ("robust", "adaptive_rbf", "pd", "computed_torque"):
        _, sc, st = make({"controller.kind": kind, "sim.t_final": 4.0, "sim.settle_time": 2.0})
        m = SIM(sc, st, False).metrics
        assert not bool(m.diverged), kind
        err[kind] = np.asarray(m.rms_error_settled)
    assert np.all(err["adaptive_rbf"] < 0.03), err
    assert np.all(err["robust"] < 0.03), err
    for baseline in ("pd", "computed_torque"):
        assert np.all(err["adaptive_rbf"] < err[baseline]), err


@pytest.mark.extended
def test_jit_equals_disable_jit():
    # 20 steps: without jit every operation of every step is dispatched on its own.
    flat = {"sim.t_final": 0.002, "sim.save_dt": 0.001, "sim.settle_time": 0.001}
    _, sc, st = make(flat)
    fast = SIM(sc, st, True)
    with jax.disable_jit():
        slow = simulate(sc, st, True)
    for a, b in zip(jax.tree_util.tree_leaves(fast), jax.tree_util.tree_leaves(slow)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)


def test_vmap_equals_single_runs():
    cfgs = [
        make(
            {
                "plant.payload_mass": 0.25 * i,
                "controller.Kp": [60.0 + 10 * i, 90.0],
                "disturbance.coulomb": [5.0 * i, 25.0],
            }
        )
        for i in range(8)
    ]
    st = cfgs[0][2]
    scs = [c[1] for c in cfgs]
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *scs)
    out = jax.jit(jax.vmap(lambda s: simulate(s, st, True)))(batch)
    for i, sc in enumerate(scs):
        single = SIM(sc, st, True)
        for a, b in zip(jax.tree_util.tree_leaves(single), jax.tree_util.tree_leaves(out)):
            np.testing.assert_allclose(b[i], a, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("precision", ["float32", "compensated"])
def test_float32_agrees_with_float64(precision):
    smooth = {"controller.sign": "tanh", "disturbance.sign": "tanh"}
    _, sc64, st = make(smooth, dtype=jnp.float64)
    _, sc32, st32 = make({**smooth, "sim.precision": precision}, dtype=jnp.float32)
    o64, o32 = SIM(sc64, st, True), SIM(sc32, st32, True)
    assert o32.trajectory.q.dtype == jnp.float32
    np.testing.assert_allclose(o32.trajectory.q, o64.trajectory.q, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(o32.trajectory.tau, o64.trajectory.tau, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(o32.metrics.rms_error, o64.metrics.rms_error, rtol=1e-3)


def test_loop_equals_plain_diffeqsolve():
    _, sc, st = make()
    ours = SIM(sc, st, True).trajectory
    ys = jax.jit(simulate_diffeqsolve, static_argnums=1)(sc, st)
    np.testing.assert_allclose(ours.q, ys.q, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ours.dq, ys.dq, rtol=1e-10, atol=1e-12)


SMOOTH = {
    "controller.sign": "tanh",
    "disturbance.sign": "tanh",
    "controller.sign_width": 0.5,
    "disturbance.sign_width": 0.5,
    "sim.t_final": 0.2,
    "sim.save_dt": 0.2,
    "sim.settle_time": 0.1,
}


@functools.cache
def _reference_q_end():
    """The smooth loop's end state by RK4 at dt = 2.5e-5 (one program for the three orders)."""
    _, sc, st = make({**SMOOTH, "sim.solver": "rk4", "sim.dt": 2.5e-5})
    return SIM(sc, st, True).trajectory.q[-1]


@pytest.mark.extended
@pytest.mark.parametrize("solver,order", [("euler", 1), ("heun", 2), ("rk4", 4)])
def test_solver_convergence_order(solver, order):
    # Three step sizes, halving: the fitted slope of log(error) against log(dt) is the order.
    dts = [1e-3, 5e-4, 2.5e-4] if order < 4 else [4e-3, 2e-3, 1e-3]
    q_ref = _reference_q_end()
    errs = []
    for dt in dts:
        _, sc, st = make({**SMOOTH, "sim.solver": solver, "sim.dt": dt})
        errs.append(float(jnp.max(jnp.abs(SIM(sc, st, True).trajectory.q[-1] - q_ref))))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert order - 0.3 < slope < order + 0.5, (slope, errs)


def test_gradient_matches_finite_differences():
    """d(loss)/d(Kp, centres, widths) on a whole rollout, float64, smooth sign."""
    flat = {
        "controller.sign": "tanh",
        "disturbance.sign": "tanh",
        "controller.sign_width": 0.1,
        "disturbance.sign_width": 0.1,
        "sim.t_final": 0.3,
        "sim.save_dt": 0.05,
        "sim.settle_time": 0.1,
        "disturbance.coulomb": [10.0, 10.0],
        **THREE_NODES,
    }
    _, sc, st = make(flat)

    def loss(params):
        Kp, cM, wC = params
        s = sc
        s = jax.tree_util.tree_map(lambda x: x, s)
        import equinox as eqx

        s = eqx.tree_at(lambda z: z.controller.Kp, s, Kp)
        s = eqx.tree_at(lambda z: z.controller.basis_M.centres, s, cM)
        s = eqx.tree_at(lambda z: z.controller.basis_C.widths, s, wC)
        out = simulate(s, st, False)
        return jnp.sum(out.metrics.rms_error**2) + 1e-4 * jnp.sum(out.metrics.rms_torque**2)

    c = sc.controller
    # Narrow widths, so the basis (and the gradient through the centres) is not flat.
    params = (c.Kp, c.basis_M.centres, c.basis_C.widths * 0.0 + 1.5)
    import equinox as eqx

    sc = eqx.tree_at(lambda z: z.controller.basis_M.widths, sc, c.basis_M.widths * 0.0 + 1.0)
    g = jax.jit(jax.grad(loss))(params)
    f = jax.jit(loss)
    rng = np.random.default_rng(0)
    for gi, (pi_idx, p) in zip(g, enumerate(params)):
        for _ in range(2):
            idx = tuple(rng.integers(0, s) for s in p.shape)
            h = 1e-5 * max(1.0, abs(float(p[idx])))
            pp = list(params)
            pp[pi_idx] = p.at[idx].add(h)
            fp = f(tuple(pp))
            pp[pi_idx] = p.at[idx].add(-h)
            fm = f(tuple(pp))
            fd = (fp - fm) / (2 * h)
            np.testing.assert_allclose(gi[idx], fd, rtol=2e-4, atol=1e-10)
        assert np.any(np.abs(np.asarray(gi)) > 0)


def test_adaptive_7_2_finite_over_10s():
    _, sc, st = make(short=False)
    assert st.t_final == 10.0
    m = SIM(sc, st, False).metrics
    assert not bool(m.diverged)
    err = np.asarray(m.rms_error_settled)
    assert np.all(np.isfinite(err)) and np.all(err < 0.05), err
    assert np.all(np.asarray(m.rms_error_settled) < np.asarray(m.rms_error))


@pytest.mark.extended
def test_sampled_controller_approaches_continuous():
    base = {
        "sim.t_final": 1.0,
        "sim.save_dt": 0.05,
        "sim.settle_time": 0.5,
        "controller.sign": "tanh",
        "disturbance.sign": "tanh",
        "controller.sign_width": 0.05,
        **THREE_NODES,
    }
    _, sc, st = make(base)
    cont = SIM(sc, st, True).trajectory.q
    gaps = []
    for rate in (250.0, 1000.0, 5000.0):
        _, sc, st = make({**base, "controller.control_rate_hz": rate})
        assert st.hold_steps == int(round(1 / (rate * 2e-4)))
        gaps.append(float(jnp.max(jnp.abs(SIM(sc, st, True).trajectory.q - cont))))
    assert gaps[0] > gaps[1] > gaps[2], gaps
    assert gaps[-1] < 2e-3, gaps


def test_heun_large_step_diverges_and_reports_no_numbers():
    """At the paper's gains Heun is stable at dt = 1e-3 here but diverges at 4e-3 (measured)."""
    flat = {"sim.dt": 4e-3, "sim.t_final": 10.0, "sim.save_dt": 0.02, "sim.settle_time": 2.0}
    _, sc, st = make(flat)
    m = SIM(sc, st, False).metrics
    assert bool(m.diverged)
    assert 0.0 < float(m.t_diverged) <= 10.0
    assert np.all(np.isnan(np.asarray(m.rms_error_settled)))


def test_metrics_agree_with_trajectory():
    _, sc, st = make(
        {
            "sim.t_final": 2.0,
            "sim.save_dt": 0.002,
            "sim.settle_time": 1.0,
            "controller.sign": "tanh",
        }
    )
    out = SIM(sc, st, True)
    tr, m = out.trajectory, out.metrics
    e = np.asarray(tr.qd - tr.q)
    t = np.asarray(tr.t)
    assert t[0] == 0.0 and abs(t[-1] - 2.0) < 1e-12
    rms = np.sqrt(np.trapezoid(e**2, t, axis=0) / 2.0)
    np.testing.assert_allclose(m.rms_error, rms, rtol=2e-2)
    s = t >= 1.0
    np.testing.assert_allclose(m.max_abs_error_settled, np.abs(e[s]).max(axis=0), rtol=2e-2)
    np.testing.assert_allclose(m.iae, np.trapezoid(np.abs(e), t, axis=0), rtol=2e-2)
    tau = np.asarray(tr.tau)
    np.testing.assert_allclose(
        m.rms_torque, np.sqrt(np.trapezoid(tau**2, t, axis=0) / 2.0), rtol=2e-2
    )
    assert np.all(np.asarray(m.max_abs_torque) >= np.abs(tau[1:]).max(axis=0) * 0.98)


def test_exact_sign_chatters_more_than_tanh():
    f = {"sim.t_final": 1.0, "sim.settle_time": 0.5}
    _, sc, st = make(f)
    tv_sign = np.asarray(SIM(sc, st, False).metrics.torque_variation)
    _, sc, st = make({**f, "controller.sign": "tanh", "controller.sign_width": 0.05})
    tv_tanh = np.asarray(SIM(sc, st, False).metrics.torque_variation)
    assert np.all(tv_sign > 2 * tv_tanh)


@pytest.mark.slow  # make test runs the floating base in the zero-amplitude test below
def test_hover_base_runs_and_differs_from_fixed():
    f = {
        "plant.model": "physical",
        "controller.kind": "robust",
        "disturbance.coulomb": [5.0, 5.0],
        "sim.t_final": 0.5,
    }
    _, sc, st = make(f)
    fixed = SIM(sc, st, True)
    _, sc, st = make({**f, "base.motion": "hover", "base.euler_amplitude": [0.2, 0.2, 0.1]})
    hover = SIM(sc, st, True)
    assert not bool(hover.metrics.diverged)
    assert float(jnp.max(jnp.abs(hover.trajectory.tau - fixed.trajectory.tau))) > 1e-2


def test_hover_at_zero_amplitude_equals_fixed_base():
    f = {
        "plant.model": "physical",
        "controller.kind": "robust",
        "sim.t_final": 0.2,
        "sim.settle_time": 0.1,
    }
    _, sc, st = make(f)
    fixed = SIM(sc, st, True)
    z = [0.0, 0.0, 0.0]
    _, sc, st = make(
        {**f, "base.motion": "hover", "base.euler_amplitude": z, "base.position_amplitude": z}
    )
    hover = SIM(sc, st, True)
    np.testing.assert_allclose(hover.trajectory.q, fixed.trajectory.q, atol=1e-10)


@pytest.mark.extended
def test_adaptive_solver_reference_run_agrees_with_rk4():
    smooth = {
        "controller.sign": "tanh",
        "disturbance.sign": "tanh",
        "controller.sign_width": 0.5,
        "disturbance.sign_width": 0.5,
        "sim.t_final": 0.3,
        "sim.save_dt": 0.05,
    }
    _, sc, st = make({**smooth, "sim.solver": "tsit5", "sim.rtol": 1e-9, "sim.atol": 1e-11})
    ref = SIM(sc, st, True)
    _, sc, st = make({**smooth, "sim.solver": "rk4"})
    ours = SIM(sc, st, True)
    np.testing.assert_allclose(ours.trajectory.q, ref.trajectory.q, atol=1e-8)
    np.testing.assert_allclose(ours.metrics.rms_error, ref.metrics.rms_error, rtol=1e-6)
    # max_abs_error, the whole run's largest |e|, from both loop paths (the adaptive one over its
    # saved samples, the fixed-step one over step means): here the start-up error at t = 0.
    e = np.abs(np.asarray(ref.trajectory.qd - ref.trajectory.q))
    assert np.all(e[0] >= e.max(axis=0))  # the premise: the error is largest at the start
    np.testing.assert_allclose(ref.metrics.max_abs_error, e[0], rtol=1e-12)
    np.testing.assert_allclose(ours.metrics.max_abs_error, e[0], atol=1e-4)
    for m in (ref.metrics, ours.metrics):
        assert np.all(m.max_abs_error >= m.max_abs_error_settled)


def test_vector_field_is_pure_function_of_state():
    _, sc, _ = make()
    y = LoopState(
        sc.q0,
        sc.dq0,
        sc.controller.init(jnp.float64),
        jax.tree_util.tree_map(jnp.zeros_like, (sc.q0,) * 4),
    )
    a = vector_field(0.1, y, (sc, None))
    b = jax.jit(vector_field)(0.1, y, (sc, None))
    for x1, x2 in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(x1, x2, rtol=1e-12)
    assert isinstance(Reference(*sc.reference(0.0)), Reference)
    assert dataclasses.is_dataclass(sc)


@pytest.mark.check
def test_solver_as_a_strategy_class_equals_its_name():
    """SimSettings takes the solver as its class (as diffrax passes solvers) or by name: the
    same run, bit for bit; an unknown class is refused."""
    import diffrax

    from ara_jax.sim import LeanRK4

    _, sc, st = make({"sim.solver": "rk4", "sim.t_final": 0.1, "sim.save_dt": 0.01,
                      "sim.settle_time": 0.05})  # fmt: skip
    by_class = dataclasses.replace(st, solver=LeanRK4)
    assert by_class.fixed_step and by_class.solver_type is LeanRK4
    a, b = SIM(sc, st, True), SIM(sc, by_class, True)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)
    assert not dataclasses.replace(st, solver=diffrax.Tsit5).fixed_step
    with pytest.raises(ValueError, match="sim.solver"):
        dataclasses.replace(st, solver=diffrax.Euler)
