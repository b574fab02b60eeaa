"""Precision (issue: float32 that agrees with float64, results that do not depend on the split).

The long acceptance runs are ``-m slow``; one representative of each runs in ``make test``.
"""

import tomllib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SIM, make

from ara_jax._errors import ConfigError
from ara_jax.app.main import find_configs_dir
from ara_jax.app.sweep import run_sweep
from ara_jax.batch.run import make_chunk_runner
from ara_jax.config.build import accessor, params_from_config
from ara_jax.config.load import config_dtype
from ara_jax.config.schema import load_toml, resolve, sim_settings
from ara_jax.config.sweep import parse_sweep
from ara_jax.sim import METRIC_NAMES, simulate_batch, simulate_diffeqsolve
from ara_jax.sim.params import apply_axes, build, cast
from ara_jax.sim.solvers import two_sum_add

F32, F64 = jnp.float32, jnp.float64


# --------------------------------------------------------------------------- the summation
@pytest.mark.check
def test_compensated_sum_does_not_drift():
    """1e5 increments of 1e-4 into 1.0: the compensated float32 sum equals the float64 sum of the
    same float32 increments (to float64 rounding); the plain float32 sum drifts visibly."""
    inc = jnp.asarray(1e-4, F32)

    @jax.jit
    def run(x0):
        def body(i, c):
            hi, lo, plain = c
            hi, lo = two_sum_add(hi, lo, inc)
            return hi, lo, plain + inc

        return jax.lax.fori_loop(0, 100_000, body, (x0, jnp.zeros_like(x0), x0))

    hi, lo, plain = run(jnp.asarray(1.0, F32))
    exact = 1.0 + 100_000 * float(np.float32(1e-4))
    assert abs(float(hi) + float(lo) - exact) < 1e-12
    assert abs(float(hi) - exact) <= np.spacing(np.float32(exact))  # hi is the rounded value
    assert abs(float(plain) - exact) > 1e-4  # what compensation removes (the test can fail)


@pytest.mark.check
def test_compensated_sum_derivative_is_the_sum_derivative():
    """jvp and grad through compensated accumulation equal those of the exact sum."""
    primals = (jnp.asarray(1.5, F64), jnp.asarray(1e-17, F64), jnp.asarray(2e-4, F64))
    tangents = (jnp.asarray(0.3, F64), jnp.asarray(0.0, F64), jnp.asarray(-2.0, F64))
    (hi, lo), (dhi, dlo) = jax.jvp(two_sum_add, primals, tangents)
    assert float(dhi) == pytest.approx(0.3 - 2.0, abs=1e-15) and float(dlo) == 0.0

    def loop(a, compensated):
        def body(i, c):
            x, x_lo = c
            dx = a * jnp.sin(x) * 1e-3
            return two_sum_add(x, x_lo, dx) if compensated else (x + dx, x_lo)

        x, x_lo = jax.lax.fori_loop(0, 500, body, (jnp.asarray(0.3, F64), jnp.asarray(0.0, F64)))
        return x + x_lo

    g_comp = jax.grad(lambda a: loop(a, True))(jnp.asarray(0.7, F64))
    g_plain = jax.grad(lambda a: loop(a, False))(jnp.asarray(0.7, F64))
    h = 1e-6
    fd = (loop(0.7 + h, True) - loop(0.7 - h, True)) / (2 * h)
    np.testing.assert_allclose(g_comp, g_plain, rtol=1e-12)
    np.testing.assert_allclose(g_comp, fd, rtol=1e-7)


# --------------------------------------------------------------------------- configuration
@pytest.mark.check
def test_precision_key_and_x64_alias():
    assert resolve({})["sim.precision"] == "compensated"
    assert config_dtype(resolve({})) == F32
    cfg = resolve({"sim": {"x64": True}})
    assert cfg["sim.precision"] == "float64" and config_dtype(cfg) == F64
    assert resolve({"sim": {"x64": False}})["sim.precision"] == "compensated"
    assert sim_settings(resolve({"sim": {"precision": "float32"}})).precision == "float32"
    with pytest.raises(ConfigError, match="sim.x64"):
        resolve({"sim": {"x64": True, "precision": "float32"}})
    with pytest.raises(ConfigError, match="sim.precision"):
        resolve({"sim": {"precision": "half"}})


@pytest.mark.check
def test_scenario_dtype_must_match_the_precision():
    _, sc32, _ = make(dtype=F32)
    _, _, st64 = make(dtype=F64)
    with pytest.raises(ValueError, match="sim.precision"):
        SIM(sc32, st64, False)


def _f64_ops(hlo: str) -> list[str]:
    return [line.strip() for line in hlo.splitlines() if "f64" in line]


@pytest.mark.parametrize("precision", ["float32", "compensated"])
def test_float32_programs_hold_no_float64_operation(precision):
    """x64 is on in this process; a float32 sweep program and a float32 gradient of the tuner's
    batch metrics still contain no f64 value (every array is built with its dtype)."""
    cfg = resolve({"sim": {"t_final": 0.02, "save_dt": 0.02, "settle_time": 0.01,
                           "precision": precision}})  # fmt: skip
    settings = sim_settings(cfg)
    base = cast(params_from_config(cfg), F32)
    axes = ((accessor("plant.payload_mass"),),)
    values = np.linspace(0.0, 2.0, 128, dtype=F32)[:, None]
    runner = make_chunk_runner(axes, settings, F32)
    assert _f64_ops(runner.lower(values, base).as_text()) == []

    scen = jax.vmap(lambda row: build(apply_axes(base, axes, row), F32))(values[:4])

    def loss(kp):
        s = eqx.tree_at(lambda x: x.controller.Kp, scen, kp)
        return jnp.sum(simulate_batch(s, settings, adjoint="discrete").rms_error)

    hlo = jax.jit(jax.grad(loss)).lower(scen.controller.Kp).as_text()
    assert _f64_ops(hlo) == []


# --------------------------------------------------------------------------- diffrax path
@pytest.mark.extended
def test_compensated_solver_through_diffeqsolve():
    """diffrax.diffeqsolve with the compensated solver: float32 states within 2e-6 rad of the
    float64 run (and of ara-jax's own compensated loop) over 1 s of the paper's 7.2 case."""
    smooth = {"controller.sign": "tanh", "disturbance.sign": "tanh", "sim.t_final": 1.0,
              "sim.save_dt": 0.05, "sim.settle_time": 0.5}  # fmt: skip
    _, sc64, st64 = make(smooth, dtype=F64)
    _, sc32, st32 = make(smooth, dtype=F32)
    dq = jax.jit(simulate_diffeqsolve, static_argnums=1)
    ys64, ys32 = dq(sc64, st64), dq(sc32, st32)
    assert ys32.q.dtype == F32
    np.testing.assert_allclose(ys32.q, ys64.q, atol=2e-6)
    ours = SIM(sc32, st32, True).trajectory
    np.testing.assert_allclose(ours.q, ys32.q, atol=2e-6)


# --------------------------------------------------------------------------- acceptance runs
# Smooth signs: with the paper's exact signs, torque_variation counts the switching of a
# discontinuous law and moved 1.5% between float32 and float64 here (chattering amplifies any
# rounding); the paper's cases below keep their exact signs.
RBF5 = {
    "controller.sign": "tanh",
    "disturbance.sign": "tanh",
    "sim.solver": "rk4",
    "sim.dt": 1e-4,
    "sim.save_dt": 0.01,
    "controller.rbf.centres": [-1.0, -0.5, 0.0, 0.5, 1.0],
}


def _agree(flat, t_final, traj_atol=None, name=""):
    """Default precision against float64: every metric within 1% (2% for max_abs_error_settled),
    and with ``traj_atol`` the tracking error along the whole trajectory."""
    flat = {**flat, "sim.t_final": t_final}
    _, sc64, st64 = make(flat, dtype=F64, short=False)
    _, sc32, st32 = make(flat, dtype=F32, short=False)
    assert st32.precision == "compensated"  # the default
    o64, o32 = SIM(sc64, st64, True), SIM(sc32, st32, True)
    for m in METRIC_NAMES:
        a, b = np.asarray(getattr(o32.metrics, m), float), np.asarray(getattr(o64.metrics, m))
        tol = 0.02 if m == "max_abs_error_settled" else 0.01
        np.testing.assert_allclose(a, b, rtol=tol, err_msg=f"{name} {m}")
    if traj_atol is not None:
        e32 = np.asarray(o32.trajectory.qd - o32.trajectory.q, float)
        e64 = np.asarray(o64.trajectory.qd - o64.trajectory.q)
        assert e32.shape[0] == st64.n_save + 1
        assert np.max(np.abs(e32 - e64)) < traj_atol, np.max(np.abs(e32 - e64))


@pytest.mark.extended
def test_rbf_rk4_fine_step_agrees_with_float64():
    """Representative: 4 s at dt = 1e-4 (4e4 RK4 steps) of a five-node RBF controller."""
    _agree(RBF5, 4.0, traj_atol=5e-5, name="rbf5 rk4")


def _paper(name):
    raw = load_toml(find_configs_dir() / f"{name}.toml")
    flat = {}
    for table, d in raw.items():
        for k, v in d.items():
            flat[f"{table}.{k}"] = v
    return flat


@pytest.mark.slow
def test_long_runs_agree_with_float64():
    """The acceptance runs: 10 s, dt = 1e-4, RK4, five-node RBF (1e5 steps; tracking error within
    5e-5 rad of float64 along the trajectory) and the paper's 7.1 and 7.2 cases (10 s)."""
    _agree(RBF5, 10.0, traj_atol=5e-5, name="rbf5 rk4")
    for case in ("paper_7_1", "paper_7_2"):
        _agree(_paper(case), 10.0, name=case)


# --------------------------------------------------------------------------- split independence
SWEEP = """
[sim]
t_final = 0.1
save_dt = 0.1
settle_time = 0.05
precision = "{precision}"
[sweep]
mode = "random"
samples = 300
seed = 11
[sweep.axes]
"plant.payload_mass" = {{ start = 0.0, stop = 2.0 }}
"disturbance.coulomb" = {{ start = 10.0, stop = 40.0 }}
"""


def _sweep(precision, chunk_size, extra="", threads=None):
    raw = tomllib.loads(SWEEP.format(precision=precision) + extra)
    raw["sweep"]["chunk_size"] = chunk_size
    cfg = resolve(raw)
    return run_sweep(cfg, parse_sweep(raw, cfg), None, progress=False, threads=threads)


def _bitwise(a, b):
    for k in a.metrics:
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k], err_msg=k)
    assert a.status == b.status


@pytest.mark.extended
@pytest.mark.parametrize(
    "precision",
    [
        "compensated",
        pytest.param("float32", marks=pytest.mark.slow),
        pytest.param("float64", marks=pytest.mark.slow),
    ],
)
def test_sweep_bitwise_independent_of_chunk_size(precision):
    """300 scenarios in chunks of 100, 256 and 300 (lanes and padding differ): the same bits."""
    runs = [_sweep(precision, c) for c in (100, 256, 300)]
    for r in runs[1:]:
        _bitwise(runs[0], r)


@pytest.mark.extended
def test_sweep_bitwise_independent_of_host_threads():
    """A chunk cut into pieces for 1, 2 or 3 host threads (aligned chunks of 256, and 300 whose
    pieces start off a group boundary): the same bits as one thread."""
    for chunk in (256, 300):
        one = _sweep("compensated", chunk, threads=1)
        for threads in (2, 3):
            _bitwise(one, _sweep("compensated", chunk, threads=threads))


@pytest.mark.slow
@pytest.mark.parametrize("base", ["fixed", "hover"])
def test_large_chunk_equals_small_chunk(base):
    """Known-bad releases: jaxlib 0.10.2 was reported to compute vmapped matrix-vector products
    with a reduction wrongly from batch 32,769 (float32, CPU). A 40,000-scenario chunk against
    chunks of 1,000, float32, on the fixed and the floating (hover) base."""
    extra = ""
    if base == "hover":
        extra = '\n[plant]\nmodel = "physical"\n[base]\nmotion = "hover"\n'
    text = SWEEP.replace("samples = 300", "samples = 40000").replace(
        "t_final = 0.1", "t_final = 0.01"
    )
    text = text.replace("save_dt = 0.1", "save_dt = 0.01").replace(
        "settle_time = 0.05", "settle_time = 0.005"
    )
    raw = tomllib.loads(text.format(precision="float32") + extra)
    out = []
    for c in (40000, 1000):
        raw["sweep"]["chunk_size"] = c
        cfg = resolve(raw)
        out.append(run_sweep(cfg, parse_sweep(raw, cfg), None, progress=False))
    _bitwise(*out)
    # The sweep maps groups of 128, so no kernel sees the large batch; a plain jit(vmap) does.
    from ara_jax.sim import simulate_trajectory

    settings = sim_settings(cfg)
    base = cast(params_from_config(cfg), F32)
    axes = ((accessor("plant.payload_mass"),),)
    values = np.linspace(0.0, 2.0, 40000, dtype=F32)[:, None]
    f = jax.jit(
        jax.vmap(
            lambda row, base: simulate_trajectory(
                build(apply_axes(base, axes, row), F32), settings, False
            ),
            in_axes=(0, None),
        )
    )
    num = values
    whole = f(num, base).metrics.rms_error
    parts = [f(num[i : i + 1000], base).metrics.rms_error for i in range(0, 40000, 1000)]
    np.testing.assert_allclose(whole, np.concatenate(parts), rtol=1e-4)


# --------------------------------------------------------------------------- the whole robot
_FREE = {"plant.model": "physical", "plant.mount": [0.0, 0.0, -0.15], "plant.payload_mass": 1.0,
         "controller.kind": "adaptive_rbf", "base.motion": "free", "flight.kind": "geometric",
         "flight.position": [0.0, 0.0, 2.0], "disturbance.sign": "tanh",
         "disturbance.sign_width": 0.01, "wind.force": [5.0, 0.0, 0.0],
         "rotors.time_constant": 0.02, "sim.save_dt": 0.01}  # fmt: skip


def _free_run(precision: str, t_final: float):
    from helpers import nested

    from ara_jax.config.build import build_free_scenario
    from ara_jax.sim.free_flight import free_outcome

    cfg = resolve(nested({**_FREE, "sim.precision": precision, "sim.t_final": t_final,
                          "sim.settle_time": min(1.0, t_final / 2)}))  # fmt: skip
    settings = sim_settings(cfg)
    sc = build_free_scenario(cfg, config_dtype(cfg))
    return cfg, settings, sc, jax.jit(lambda s: free_outcome(s, settings))


@pytest.mark.extended
def test_a_free_base_takes_the_compensated_precision_in_float32():
    """``sim.precision = "compensated"`` means on a free base what it means on a prescribed one:
    float32 arithmetic with the state accumulated by two-sum. Its compiled program holds no
    float64 value (the lowered one has Python scalars' float64 constants, ``jnp.clip(x, 0.0,
    ...)`` and the like, each converted to float32 where it is used and folded by XLA)."""
    import re

    cfg, settings, sc, run = _free_run("compensated", 0.02)
    assert settings.compensated and settings.dtype == F32 and not cfg["sim.x64"]
    hlo = run.lower(sc).compile().as_text()
    assert [line for line in hlo.splitlines() if re.search(r"\bf64\[", line)] == []
    assert re.search(r"\bf32\[", hlo)  # the check reads the types as the text writes them


@pytest.mark.extended
def test_the_free_base_compensated_run_agrees_with_float64():
    """The whole robot's closed loop for 3 s (case 7.2 on the adaptive RBF arm, geometric flight,
    wind, rotor lags): compensated float32 against float64, its joint angles and body position
    at least 5x closer than plain float32's (measured: 1.0e-5 against 2.4e-4 rad, 1.3e-6 against
    4.2e-5 m), and its headline metric the same to 1e-5 relative."""
    runs = {p: _free_run(p, 3.0) for p in ("float64", "float32", "compensated")}
    out = {p: r[3](r[2]) for p, r in runs.items()}
    ref = out["float64"][1].state

    def err(p, field):
        got = np.asarray(getattr(out[p][1].state, field), np.float64)
        return np.abs(got - np.asarray(getattr(ref, field))).max()

    for field in ("q", "p"):
        assert err("compensated", field) * 5 < err("float32", field), field
    m64 = float(out["float64"][0]["ee_error_rms_settled"])
    np.testing.assert_allclose(float(out["compensated"][0]["ee_error_rms_settled"]), m64,
                               rtol=1e-5)  # fmt: skip
