"""Contract tests over the registries beyond the controller kinds (tests/test_registries.py):
the flight kinds, the base kinds, the signs, the solvers and the whole robot's metrics, one
parametrised test each over its registry, so a kind added without a test of its own is still
checked.

- every flight kind builds from its declared defaults, runs jitted, ``vmap`` equals its single
  runs, a forward-mode derivative along its own gains is finite (the whole robot's loop has no
  adjoint), and its gains round-trip through tuned.json's ``flight`` block;
- every base kind's [base] keys reach the tree the loop reads, and its loop jits, ``vmap``
  equals its single runs, and a metric's derivative along the arm's gains is finite;
- every sign is odd, within [-1, 1], the exact sign away from its width, jits and vmaps, and
  a smooth one has a finite, positive slope at 0;
- every solver runs the arm jitted and lands near RK4 at a fine step;
- every metric of the whole robot (:data:`~ara_jax.sim.metrics.FLIGHT_METRICS`) equals an
  independent NumPy reading of the same samples, jits, vmaps and has a finite gradient.
"""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import FREE_PD, make, nested, scaled

from ara_jax._declare import specs
from ara_jax.app.main import main
from ara_jax.config.build import build_free_scenario, params_from_config
from ara_jax.config.gains import flight_gains
from ara_jax.config.load import load_config
from ara_jax.config.schema import resolve, sim_settings
from ara_jax.control.flight import FLIGHT_KINDS
from ara_jax.control.sign import SIGN_KINDS, SMOOTH_SIGNS, make_sign
from ara_jax.model.base import BASE_KINDS
from ara_jax.sim.free_flight import free_outcome
from ara_jax.sim.loops import loop_of
from ara_jax.sim.metrics import FLIGHT_METRICS, METRIC_UNITS, FlightSamples
from ara_jax.sim.simulate import simulate_trajectory
from ara_jax.sim.solvers import ADAPTIVE, FIXED_STEP

FLIGHTS = sorted(FLIGHT_KINDS.keys())


# --------------------------------------------------------------------------- flight kinds
def _free(kind: str, **extra):
    flat = {"plant.model": "physical", "plant.mount": [0.0, 0.0, -0.15],
            "disturbance.coulomb": [0.0, 0.0], "controller.kind": "pd", "base.motion": "free",
            "flight.kind": kind, "sim.t_final": 0.02, "sim.save_dt": 0.01,
            "sim.settle_time": 0.01, **extra}  # fmt: skip
    cfg = resolve(nested(flat))
    return cfg, build_free_scenario(cfg, jnp.float64), sim_settings(cfg)


@pytest.mark.extended
@pytest.mark.parametrize("kind", FLIGHTS)
def test_every_flight_kind_jits_vmaps_and_differentiates_forward(kind):
    _, sc, st = _free(kind)
    run = jax.jit(lambda s: free_outcome(s, st)[0])
    one = run(sc)
    assert np.isfinite(float(one["tilt_max"])) and not bool(one["diverged"]), kind
    # the same structure, another start: the body 1 cm off its set point
    _, other, _ = _free(kind, **{"initial.base_position": [0.01, 0.0, 2.0]})
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), sc, other)
    many = jax.jit(jax.vmap(lambda s: free_outcome(s, st)[0]))(both)
    for single, i in ((one, 0), (run(other), 1)):
        for name in ("base_position_error_rms", "ee_error_rms_settled", "thrust_max_used"):
            np.testing.assert_allclose(
                np.asarray(many[name])[i], np.asarray(single[name]),
                rtol=1e-10, atol=1e-14, err_msg=f"{kind} {name}",
            )  # fmt: skip
    # forward mode along every gain the kind writes to tuned.json (all ones as the tangent)
    gains = flight_gains(kind)
    if not gains:  # an open-loop flight has no gains to tune
        return

    def loss(g):
        fl = eqx.tree_at(lambda f: [getattr(f, k) for k in gains], sc.flight, list(g.values()))
        m = free_outcome(eqx.tree_at(lambda s: s.flight, sc, fl), st)[0]
        return m["base_position_error_rms"] + m["ee_error_rms_settled"]

    g0 = {k: getattr(sc.flight, k) for k in gains}
    tangent = jax.tree_util.tree_map(jnp.ones_like, g0)
    _, d = jax.jit(lambda g, t: jax.jvp(loss, (g,), (t,)))(g0, tangent)
    assert np.isfinite(float(d)), kind


@pytest.mark.parametrize("kind", FLIGHTS)
def test_every_flight_kind_round_trips_through_tuned_json(kind, tmp_path, capsys):
    """``export`` of a free base writes the kind's gains in a ``flight`` block (none for a kind
    without gains); each float 1.25x, applied by ``--gains``, gives the config those values,
    and exported again writes them back."""
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text(FREE_PD.replace("[flight]\n", f'[flight]\nkind = "{kind}"\n'))
    gains = tmp_path / "tuned.json"
    assert main(["export", str(cfg_path), "--out", str(gains)]) == 0
    doc = json.loads(gains.read_text())
    if not flight_gains(kind):
        assert "flight" not in doc, kind
        return
    assert doc["flight"]["kind"] == kind
    assert set(flight_gains(kind)) <= set(doc["flight"])
    other = {**doc, "flight": scaled(doc["flight"], 1.25)}
    (tmp_path / "other.json").write_text(json.dumps(other))
    cfg = load_config(str(cfg_path), (), str(tmp_path / "other.json"))
    for g in flight_gains(kind):
        np.testing.assert_array_equal(
            np.broadcast_to(np.asarray(cfg[f"flight.{g}"], float), np.shape(other["flight"][g])),
            other["flight"][g], err_msg=g,
        )  # fmt: skip
    again = tmp_path / "again.json"
    assert main(["export", str(cfg_path), "--gains", str(tmp_path / "other.json"),
                 "--out", str(again)]) == 0  # fmt: skip
    assert json.loads(again.read_text())["flight"] == other["flight"]
    capsys.readouterr()


# --------------------------------------------------------------------------- signs
@pytest.mark.check
@pytest.mark.parametrize("kind", sorted(SIGN_KINDS))
def test_every_sign_is_odd_bounded_and_the_sign_away_from_its_width(kind):
    width = 0.05
    s = make_sign(kind, jnp.asarray(width, jnp.float64))
    x = jnp.linspace(-1.0, 1.0, 401, dtype=jnp.float64)
    y = np.asarray(jax.jit(jax.vmap(s))(x))
    np.testing.assert_allclose(y, np.asarray([s(xi) for xi in x]), atol=2e-15)  # vmap = singles
    np.testing.assert_allclose(y, -y[::-1], atol=1e-15)  # odd
    assert np.all(np.abs(y) <= 1.0)
    far = np.abs(np.asarray(x)) >= 20 * width  # tanh is within 2e-17 of 1 at 20 widths
    np.testing.assert_allclose(y[far], np.sign(np.asarray(x))[far], atol=1e-12)
    if kind in SMOOTH_SIGNS:
        slope = float(jax.grad(s)(jnp.asarray(0.0, jnp.float64)))
        assert np.isfinite(slope) and slope > 0.0, kind
        # monotone: a smooth sign never turns back
        assert np.all(np.diff(y) >= -1e-15), kind


# --------------------------------------------------------------------------- solvers
@pytest.mark.extended
@pytest.mark.parametrize("solver", sorted({**FIXED_STEP, **ADAPTIVE}))
def test_every_solver_runs_the_arm_and_lands_near_rk4(solver):
    """0.1 s of the paper's case at dt 1e-4 (friction smooth, so that every order converges):
    each solver's final state near RK4's, jitted: a fixed-step solver of order p within
    10 dt^p rad (its global error's order; measured: Euler 1.0e-5, Heun 1.9e-8), an adaptive
    one within 1e-6 rad (its tolerances')."""
    flat = {"sim.t_final": 0.1, "sim.save_dt": 0.05, "sim.settle_time": 0.05, "sim.dt": 1e-4,
            "disturbance.sign": "tanh", "disturbance.sign_width": 0.05}  # fmt: skip

    def final(name):
        _, sc, st = make({**flat, "sim.solver": name})
        tr = jax.jit(lambda s: simulate_trajectory(s, st, True).trajectory)(sc)
        return np.asarray(tr.q[-1])

    ref = final("rk4")
    got = final(solver)
    assert np.all(np.isfinite(got)), solver
    dt = flat["sim.dt"]
    tol = max(10 * dt ** FIXED_STEP[solver]().order(None), 1e-9) if solver in FIXED_STEP else 1e-6
    np.testing.assert_allclose(got, ref, rtol=0, atol=tol, err_msg=solver)


# --------------------------------------------------------------------------- metrics
def _samples(rng, T=40, k=8, n=2, dtype=np.float64) -> FlightSamples:
    t = np.linspace(0.0, 1.0, T)
    return FlightSamples(
        t=t, e_base=np.abs(rng.normal(size=T)), tilt=np.abs(rng.normal(size=T)) * 0.1,
        e_ee=np.abs(rng.normal(size=T)), settled=t >= 0.5,
        saturated=rng.random((T, k)) < 0.1, thrust=rng.uniform(0.0, 50.0, (T, k)),
        e_joint=np.abs(rng.normal(size=(T, n))), tau=rng.normal(size=(T, n)) * 30,
    )  # fmt: skip


def _rms(x):
    return np.sqrt(np.mean(np.square(x), axis=0))


#: Each metric read independently (NumPy, from its definition): a metric added to
#: FLIGHT_METRICS without a reading here fails the test below.
READINGS = {
    "base_position_error_rms": lambda S: _rms(S.e_base),
    "base_position_error_max": lambda S: np.max(S.e_base),
    "tilt_max": lambda S: np.max(S.tilt),
    "ee_error_rms_settled": lambda S: _rms(S.e_ee[S.settled]),
    "ee_error_max": lambda S: np.max(S.e_ee),
    "rotor_saturation_fraction": lambda S: np.count_nonzero(S.saturated) / S.saturated.size,
    "thrust_min": lambda S: np.min(S.thrust),
    "thrust_max_used": lambda S: np.max(S.thrust),
    "rms_error_settled": lambda S: _rms(S.e_joint[S.settled]),
    "max_abs_error_settled": lambda S: np.max(S.e_joint[S.settled], axis=0),
    "max_abs_error": lambda S: np.max(S.e_joint, axis=0),
    "max_abs_torque": lambda S: np.max(np.abs(S.tau), axis=0),
}


@pytest.mark.check
@pytest.mark.parametrize("metric", FLIGHT_METRICS, ids=lambda m: m.name)
def test_every_metric_of_the_whole_robot_reads_its_samples(metric):
    rng = np.random.default_rng(0)
    S = _samples(rng)
    Sj = FlightSamples(*(jnp.asarray(x) for x in S))
    got = np.asarray(jax.jit(metric.value)(Sj))
    assert got.shape == ((2,) if metric.per_joint else ()), metric.name
    np.testing.assert_allclose(got, READINGS[metric.name](S), rtol=1e-12, err_msg=metric.name)
    if metric.per_joint:  # named and measured as the prescribed loop's metric of that name
        assert METRIC_UNITS[metric.name] == metric.unit
    # vmap over three runs' samples equals each alone
    many = [FlightSamples(*(jnp.asarray(x) for x in _samples(rng))) for _ in range(3)]
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *many)
    batched = np.asarray(jax.vmap(metric.value)(stacked))
    for i, one in enumerate(many):
        np.testing.assert_array_equal(batched[i], np.asarray(metric.value(one)))

    # a finite gradient through every float field it reads (the tuner differentiates them)
    def total(floats):
        return jnp.sum(metric.value(Sj._replace(**floats)))

    floats = {f: getattr(Sj, f) for f in ("e_base", "tilt", "e_ee", "thrust", "e_joint", "tau")}
    g = jax.grad(total)(floats)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in g.values()), metric.name


# --------------------------------------------------------------------------- base kinds
BASES = sorted(BASE_KINDS.keys())


def _base_tree(kind: str, **extra):
    flat = {"base.motion": kind, "plant.model": "physical", "sim.precision": "float64",
            "plant.mount": [0.0, 0.0, -0.15], "controller.kind": "pd",
            "sim.t_final": 0.02, "sim.save_dt": 0.01, "sim.settle_time": 0.01, **extra}  # fmt: skip
    cfg = resolve(nested(flat))
    return cfg, params_from_config(cfg), sim_settings(cfg)


@pytest.mark.check
@pytest.mark.parametrize("kind", BASES)
def test_every_base_kind_round_trips_through_its_config(kind):
    """Each numeric key the kind declares in [base], given at 1.05x its default (or 0.01 where
    the default is 0: a robot the rotors still hold), is that value in the parameter tree the
    loop reads."""
    declared = {k: f for k, f in specs(BASE_KINDS[kind]).items() if f.numeric}
    given = {}
    for name, f in declared.items():
        d = np.asarray(f.default, float)
        given[f"base.{name}"] = (np.where(d == 0, 0.01, 1.05 * d)).tolist()
    _, tree, _ = _base_tree(kind, **given)
    for key, v in given.items():
        got = np.asarray(getattr(tree.base, key.split(".")[1]), float)
        np.testing.assert_allclose(np.broadcast_to(got, np.shape(v)), v, err_msg=key)


@pytest.mark.extended
@pytest.mark.parametrize("kind", BASES)
def test_every_base_kind_jits_vmaps_and_differentiates(kind):
    """Each base kind's loop (:func:`~ara_jax.sim.loops.loop_of`): its outcome jits, ``vmap``
    over two starts equals the single runs (1e-10), and the derivative of its first metric
    along the arm's Kp is finite, by reverse mode where the loop declares it, else forward."""
    _, tree, st = _base_tree(kind)
    loop = loop_of(tree)

    def entries(t):
        out = loop.outcome(t, st, jnp.float64)
        return out._asdict() if hasattr(out, "_asdict") else out  # the prescribed loop's Metrics

    run = jax.jit(entries)
    other = eqx.tree_at(lambda t: t.initial.q, tree, np.asarray(tree.initial.q) + 0.01)
    one, two = run(tree), run(other)
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), tree, other)
    many = jax.jit(jax.vmap(entries))(both)
    name = loop.metric_names[0]
    for single, i in ((one, 0), (two, 1)):
        np.testing.assert_allclose(np.asarray(many[name])[i], np.asarray(single[name]),
                                   rtol=1e-10, atol=1e-14, err_msg=f"{kind} {name}")  # fmt: skip

    def metric(kp):
        t = eqx.tree_at(lambda t: t.controller.Kp, tree, kp)
        return jnp.sum(jnp.asarray(entries(t)[name]))

    kp = jnp.asarray(tree.controller.Kp, jnp.float64)
    if loop.reverse_mode:
        d = jax.jit(jax.grad(metric))(kp)
    else:
        d = jax.jit(lambda k: jax.jvp(metric, (k,), (jnp.ones_like(k),))[1])(kp)
    assert np.all(np.isfinite(np.asarray(d))), kind
