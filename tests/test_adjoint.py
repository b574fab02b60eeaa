"""The discrete adjoint of the fixed-step loop (ara_jax.sim.adjoint, simulate_batch)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SIM, THREE_NODES, make

import ara_jax as aj
from ara_jax.sim import simulate_batch
from ara_jax.sim.adjoint import block_length, fixed_step_loop


def _toy_step(n, carry, p):
    """A damped pendulum with a running cost, a flag and an integer-indexed forcing."""
    (x, v, cost), flag = carry
    t = n.astype(x.dtype) * 0.01
    a = -p["k"] * jnp.sin(x) - p["c"] * v + p["f"] * jnp.cos(3.0 * t)
    x1, v1 = x + 0.01 * v, v + 0.01 * a
    return (x1, v1, cost + 0.01 * x1**2), flag | (jnp.abs(x1) > 10.0)


def _plain(carry0, p, n):
    return jax.lax.fori_loop(0, n, lambda i, c: _toy_step(i, c, p), carry0)


@pytest.mark.parametrize(("n", "block"), [(1, 1), (7, 3), (9, 3), (10, 4), (25, 5), (12, 50)])
def test_fixed_step_loop_value_and_gradient_equal_the_plain_loop(n, block):
    p = {"k": jnp.asarray(2.0), "c": jnp.asarray(0.3), "f": jnp.asarray(0.7)}
    c0 = ((jnp.asarray(0.4), jnp.asarray(-0.2), jnp.asarray(0.0)), jnp.asarray(False))

    def loss(loop, c0, p):
        (x, v, cost), _ = loop(c0, p)
        return cost + 0.5 * x * v

    ours = lambda c, q: fixed_step_loop(_toy_step, c, q, n, block)  # noqa: E731
    ref = lambda c, q: _plain(c, q, n)  # noqa: E731
    np.testing.assert_allclose(loss(ours, c0, p), loss(ref, c0, p), rtol=1e-14)
    g_ours = jax.grad(lambda c, q: loss(ours, c, q), argnums=(0, 1), allow_int=True)(c0, p)
    g_ref = jax.grad(lambda c, q: loss(ref, c, q), argnums=(0, 1), allow_int=True)(c0, p)
    for a, b in zip(jax.tree_util.tree_leaves(g_ours), jax.tree_util.tree_leaves(g_ref)):
        if a.dtype == jax.dtypes.float0:
            continue
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


def test_block_length_is_about_sqrt_n():
    assert block_length(1) == 1
    assert block_length(15000) == 123
    assert block_length(100) == 10
    for n in (2, 17, 1000, 50_000):
        b = block_length(n)
        assert b * b >= n and (b - 1) ** 2 < n


def _batch(cfg_over, payloads):
    scen = []
    for m in payloads:
        cfg, s, settings = make({**cfg_over, "plant.payload_mass": m})
        scen.append(s)
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *scen)
    return stacked, settings


ADAPTIVE = {
    "plant.preset": "paper_7_2",
    "plant.model": "lumped",
    "controller.kind": "adaptive_rbf",
    "controller.sign": "tanh",
    "controller.sign_width": 0.1,
    "disturbance.sign": "tanh",
    "disturbance.sign_width": 0.2,
    "sim.t_final": 0.2,
    "sim.save_dt": 0.2,
    "sim.settle_time": 0.1,
    **THREE_NODES,
}


@pytest.mark.parametrize("extra", [{}, {"controller.control_rate_hz": 500.0}])
def test_simulate_batch_equals_single_runs(extra):
    scen, settings = _batch({**ADAPTIVE, **extra}, [0.0, 1.3])
    m = jax.jit(lambda s: simulate_batch(s, settings, "discrete"))(scen)
    for i in range(2):
        one = jax.tree_util.tree_map(lambda x, i=i: x[i], scen)
        ref = SIM(one, settings, False).metrics
        for a, b in zip(m, ref):
            np.testing.assert_allclose(np.asarray(a)[i], b, rtol=1e-12, atol=1e-15)


@pytest.mark.extended
@pytest.mark.long
def test_discrete_adjoint_gradient_equals_checkpointed_autodiff():
    # Gradients of a loss of the metrics w.r.t. controller gains, RBF centres and widths and the
    # plant's payload: the custom adjoint against JAX's transpose of the same loop (float64).
    scen, settings = _batch(ADAPTIVE, [0.2, 1.7])

    def loss(theta, adjoint):
        c = scen.controller
        c = eqx.tree_at(lambda c: c.Kp, c, c.Kp * theta["kp"])
        c = eqx.tree_at(lambda c: c.basis_C.centres, c, c.basis_C.centres * theta["cs"])
        c = eqx.tree_at(lambda c: c.basis_M.widths, c, c.basis_M.widths * theta["w"])
        c = eqx.tree_at(lambda c: c.gamma_G, c, c.gamma_G * theta["gG"])
        m = simulate_batch(eqx.tree_at(lambda s: s.controller, scen, c), settings, adjoint)
        return (
            jnp.sum(m.rms_error**2)
            + 1e-6 * jnp.sum(m.rms_torque**2)
            + 1e-7 * jnp.sum(m.torque_variation)
        )

    theta = {k: jnp.asarray(v) for k, v in {"kp": 1.1, "cs": 0.9, "w": 1.2, "gG": 0.8}.items()}
    v_d, g_d = jax.jit(jax.value_and_grad(lambda t: loss(t, aj.DiscreteAdjoint())))(theta)
    v_c, g_c = jax.jit(jax.value_and_grad(lambda t: loss(t, aj.CheckpointAdjoint())))(theta)
    np.testing.assert_allclose(v_d, v_c, rtol=1e-13)
    for k in theta:
        assert abs(float(g_c[k])) > 0, k
        np.testing.assert_allclose(g_d[k], g_c[k], rtol=1e-9, err_msg=k)


def test_discrete_adjoint_is_reverse_mode_only_and_checks_its_name():
    scen, settings = _batch(ADAPTIVE, [0.5])
    with pytest.raises(ValueError, match="adjoint"):
        simulate_batch(scen, settings, "backsolve")

    def f(kp):
        s = eqx.tree_at(lambda s: s.controller.Kp, scen, scen.controller.Kp * kp)
        return jnp.sum(simulate_batch(s, settings, "discrete").rms_error)

    with pytest.raises(TypeError):
        jax.jvp(f, (jnp.asarray(1.0),), (jnp.asarray(1.0),))


def test_adjoint_strategies_and_their_names_are_the_same_programs():
    """The strategy objects and the names kept from version 0.1 give the same metrics, bit for
    bit; anything else is refused with the parameter's name."""
    from ara_jax.sim.adjoints import ADJOINTS

    scen, settings = _batch(ADAPTIVE, [0.4, 1.1])
    for name, cls in ADJOINTS.items():
        assert issubclass(cls, aj.AbstractAdjoint)
        a = simulate_batch(scen, settings, name)
        b = simulate_batch(scen, settings, cls())
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    default = simulate_batch(scen, settings)
    named = simulate_batch(scen, settings, "checkpoint")
    np.testing.assert_array_equal(default.rms_error, named.rms_error)
    with pytest.raises(TypeError, match="adjoint"):
        simulate_batch(scen, settings, 3)
