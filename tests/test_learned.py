"""A learned basis (issue 26): an MLP per network in place of the Gaussians, adapted online by the
same laws, trained offline through the closed loop (docs/learned.md)."""

import json
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SIM, make

from ara_jax.app.main import main
from ara_jax.config.gains import apply_gains, gains_from_config, load_gains, validate_gains
from ara_jax.config.schema import resolve
from ara_jax.config.tune import config_values, make_problem, parse_tune, tuned_raw
from ara_jax.control.basis import RBF_INPUTS
from ara_jax.control.mlp import MLPBasis, init_weights, n_weights, net_slices
from ara_jax.tune import tune as tune_mod
from ara_jax.tune.tune import _compiled

MLP = {"controller.rbf.basis": "mlp"}


@pytest.mark.check
def test_default_weights_are_seeded_and_laid_out():
    a = init_weights(RBF_INPUTS, (16, 16), 7, seed=3)
    assert np.array_equal(a, init_weights(RBF_INPUTS, (16, 16), 7, seed=3))
    assert not np.array_equal(a, init_weights(RBF_INPUTS, (16, 16), 7, seed=4))
    # M: 2 -> 16 -> 16 -> 7, C: 4 -> ..., G as M
    per = {n: 16 * i + 16 + 16 * 16 + 16 + 7 * 16 + 7 for n, i in RBF_INPUTS.items()}
    assert n_weights(RBF_INPUTS, (16, 16), 7) == a.size == sum(per.values())
    sl = net_slices(RBF_INPUTS, (16, 16), 7)
    assert sl["M"] == (0, per["M"]) and sl["G"][1] == a.size
    cfg = resolve({"controller": {"rbf": {"basis": "mlp"}, "mlp": {"seed": 3}}})
    assert np.array_equal(cfg["controller.mlp.weights"], a)


@pytest.mark.check
def test_features_are_bounded_over_the_state_bounds():
    """The bound the adaptive law's argument needs (docs/learned.md#bound): every feature in
    (0, 1) for the sigmoid output (in (-1, 1) for tanh), at any state; checked over the state
    bounds |q| <= pi, |dq| <= 10 rad/s, and far outside them, for the default weights and for
    weights 30 times larger (the bound does not depend on the weights)."""
    for output, lo in (("sigmoid", 0.0), ("tanh", -1.0)):
        for scale in (1.0, 30.0):
            _, sc, _ = make({**MLP, "controller.mlp.output": output,
                             "controller.mlp.init_scale": scale})  # fmt: skip
            g = np.linspace(-np.pi, np.pi, 9)
            for net, span in (("M", np.pi), ("C", 10.0), ("G", np.pi)):
                basis = getattr(sc.controller, f"basis_{net}")
                n_in = RBF_INPUTS[net]
                pts = np.stack(np.meshgrid(*[g * span / np.pi] * n_in), -1).reshape(-1, n_in)
                pts = np.concatenate([pts, 1e3 * pts])
                xi = np.asarray(jax.vmap(basis)(jnp.asarray(pts)))
                assert xi.shape == (len(pts), 7)
                assert np.all(xi >= lo) and np.all(xi <= 1.0)
                assert np.ptp(xi) > 0.1  # the features vary over the states: not constant


def test_frozen_random_mlp_keeps_case_7_2_bounded():
    """The paper's case 7.2 (10 s, the defaults: 1 kg payload, the paper's gains) with frozen
    random MLP features (no training): the online law keeps the loop bounded and tracking."""
    _, sc, st = make(MLP, short=False)
    out = SIM(sc, st, True)
    m, tr = out.metrics, out.trajectory
    assert not bool(m.diverged) and np.all(np.isfinite(np.asarray(tr.q)))
    late = np.asarray(tr.t) >= 2.0
    e = np.abs(np.asarray(tr.q) - np.asarray(tr.qd))[late]
    assert e.max() < 0.15, e.max(axis=0)  # rad, after the start-up transient
    assert np.abs(np.asarray(tr.tau)).max() < 500.0  # N m: no runaway of the adapted weights
    # the adapted estimates (diagnostics) stay finite and bounded too
    assert np.all(np.isfinite(np.asarray(tr.diagnostics)))
    assert np.abs(np.asarray(tr.diagnostics)).max() < 1e3


def test_gaussian_through_the_mlp_path_equals_today_bit_for_bit():
    """The controller with each network's basis an MLP-shaped chain whose one layer is the
    Gaussian RBF (the learned basis's code path: a stack of the inputs, the layers, the features
    read back one by one) runs the Gaussian controller's closed loop bit for bit in float64."""
    _, sc, st = make(short=True)
    ctrl = sc.controller
    wrapped = ctrl
    for net, n_in in RBF_INPUTS.items():
        g = getattr(ctrl, f"basis_{net}")
        m = MLPBasis((g,), n_in, g.nodes)
        wrapped = eqx_set(wrapped, f"basis_{net}", m)
    a = SIM(sc, st, True)
    b = SIM(eqx_set(sc, "controller", wrapped), st, True)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)


def eqx_set(module, name, value):
    import equinox as eqx

    return eqx.tree_at(lambda m: getattr(m, name), module, value)


LEARN = """
[sim]
t_final = 0.4
settle_time = 0.1
save_dt = 0.01
x64 = true
[disturbance]
sign = "tanh"
sign_width = 0.2
[controller.rbf]
basis = "mlp"
[controller.mlp]
hidden = [4]
nodes = 3
[tune]
method = "gradient"
gradient = "reverse"
params = ["controller.mlp", "controller.Kp"]
steps = 2
t_final = 0.2
train_sign_width = 0.2
[tune.train]
mode = "random"
samples = 2
seed = 1
[tune.train.axes]
"plant.payload_mass" = { start = 0.0, stop = 2.0 }
[tune.validate]
mode = "random"
samples = 1
seed = 2
[tune.validate.axes]
"plant.payload_mass" = { start = 0.0, stop = 2.0 }
"""


def _setup(text=LEARN):
    raw = tomllib.loads(text)
    spec = parse_tune(raw, resolve(raw))
    return raw, spec, make_problem(raw, spec)


@pytest.mark.extended
def test_gradient_in_the_mlp_weights_equals_finite_differences():
    """The discrete adjoint's gradient of the training loss in every MLP weight (and a gain
    beside them), float64, against central differences along random directions: 1e-6."""
    _, _, setup = _setup()
    prob = setup.problem
    loss_j, vg_j, _ = _compiled(prob, programs=tune_mod.Programs(threads=1))
    train = prob.batches["train"]
    th = {k: jnp.asarray(v, jnp.float64) for k, v in prob.theta0.items()}
    assert th["controller.mlp"].shape == (n_weights(RBF_INPUTS, (4,), 3),)
    val, g = vg_j(th, train)
    np.testing.assert_allclose(val, loss_j(th, train), rtol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(3):
        d = {k: jnp.asarray(rng.standard_normal(np.shape(v))) for k, v in th.items()}
        d["controller.Kp"] = 0.0 * d["controller.Kp"]  # the weights' directions alone
        h = 1e-4
        lp = loss_j({k: th[k] + h * d[k] for k in th}, train)
        lm = loss_j({k: th[k] - h * d[k] for k in th}, train)
        fd = float(lp - lm) / (2 * h)
        an = float(sum(jnp.vdot(g[k], d[k]) for k in th))
        assert abs(fd) > 1e-8
        assert abs(an - fd) <= 1e-6 * abs(fd), (an, fd)


@pytest.mark.check
def test_tuned_weights_reach_the_config_and_tuned_json(tmp_path):
    """What the tuner writes: the tuned weights in the evaluation config (tuned_raw) and in
    tuned.json, inline; --gains applies them exactly; a wrong length is refused naming the
    field."""
    raw, _, setup = _setup()
    theta = {k: np.asarray(v) + 0.01 for k, v in setup.problem.theta0.items()}
    vals = config_values(setup, theta)
    np.testing.assert_array_equal(vals["controller.mlp.weights"], theta["controller.mlp"])
    cfg = resolve(tuned_raw(setup, theta))
    np.testing.assert_array_equal(cfg["controller.mlp.weights"], theta["controller.mlp"])
    doc = json.loads(json.dumps(gains_from_config(cfg)))
    validate_gains(doc)
    assert doc["controller"]["rbf"]["basis"] == "mlp" and "nodes" not in doc["controller"]["rbf"]
    back = resolve(apply_gains({"sim": raw["sim"]}, doc))
    np.testing.assert_array_equal(back["controller.mlp.weights"], theta["controller.mlp"])
    assert back["controller.mlp.hidden"] == (4,) and back["controller.mlp.nodes"] == 3
    bad = json.loads(json.dumps(doc))
    bad["controller"]["mlp"]["weights"] = bad["controller"]["mlp"]["weights"][:-1]
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(bad))
    with pytest.raises(Exception, match=r"controller\.mlp\.weights: expected \d+ numbers"):
        load_gains(p)


@pytest.mark.check
def test_tune_params_of_the_mlp_need_its_basis():
    raw = tomllib.loads(LEARN.replace('basis = "mlp"', 'basis = "gaussian"'))
    with pytest.raises(Exception, match="controller.mlp needs controller.rbf.basis = 'mlp'"):
        parse_tune(raw, resolve(raw))
    raw = tomllib.loads(LEARN.replace('"controller.Kp"', '"controller.rbf.width_M"'))
    with pytest.raises(Exception, match="the mlp basis .* has none"):
        parse_tune(raw, resolve(raw))
    _, spec, setup = _setup(LEARN.replace('"controller.mlp",', '"controller.mlp.C",'))
    (p, _) = setup.problem.params
    lo, hi = net_slices(RBF_INPUTS, (4,), 3)["C"]
    assert (p.start, p.stop) == (lo, hi) and setup.problem.theta0[p.name].shape == (hi - lo,)


@pytest.mark.check
def test_cli_export_and_validate_carry_the_weights(tmp_path, capsys):
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text('[controller.rbf]\nbasis = "mlp"\n[controller.mlp]\nhidden = [8]\n')
    assert main(["export", str(cfg_path), "--out", str(tmp_path / "g.json")]) == 0
    doc = load_gains(tmp_path / "g.json")
    w = resolve(tomllib.loads(cfg_path.read_text()))["controller.mlp.weights"]
    assert doc["controller"]["mlp"]["weights"] == w.tolist()
    assert main(["validate", str(tmp_path / "g.json"), str(cfg_path)]) == 0
    doc["controller"]["mlp"]["activation"] = "sine"
    (tmp_path / "b.json").write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["validate", str(tmp_path / "b.json")]) == 2
    err = capsys.readouterr().err
    assert "controller.mlp.activation: expected one of" in err and "Traceback" not in err


@pytest.mark.check
def test_the_shipped_study_is_its_configs_result():
    """experiments/tuned/tune_learned.json was made by experiments/tune_learned.toml as shipped
    (the tuner's hash of the whole config), holds a learned basis of its structure, and loads."""
    from ara_jax.config.load import load_raw
    from ara_jax.config.tune import tune_hash

    doc = load_gains("experiments/tuned/tune_learned.json")
    raw = load_raw("experiments/tune_learned.toml")
    assert doc["provenance"]["tune_sha256"] == tune_hash(raw)
    mlp = doc["controller"]["mlp"]
    assert mlp["hidden"] == raw["controller"]["mlp"]["hidden"] and mlp["nodes"] == 7
    assert len(mlp["weights"]) == n_weights(RBF_INPUTS, mlp["hidden"], 7) == 1349
    assert doc["metrics"]["after"]["validate"]["diverged"] == 0


@pytest.mark.check
def test_a_sweep_axis_sets_one_weight_of_the_leaf():
    """The flat weights are a leaf as any other: a sweep axis on one of its elements sets that
    element of the built controller's first layer (M's W[0, 0]) and nothing else."""
    from ara_jax.config.sweep import parse_sweep, sweep_axes, sweep_base
    from ara_jax.sim.params import apply_axes, build

    raw = {"controller": {"rbf": {"basis": "mlp"}, "mlp": {"hidden": [4]}}}
    cfg = resolve(raw)
    table = {"mode": "grid", "axes": {"controller.mlp.weights[0]": {"values": [0.0, 3.0]}}}
    spec = parse_sweep({"sweep": table}, cfg)
    base, axes = sweep_base(cfg, spec), sweep_axes(cfg, spec)
    w0 = cfg["controller.mlp.weights"]
    for v in (0.0, 3.0):
        tree = apply_axes(base, axes, jnp.asarray([v]))
        w = np.asarray(tree.controller.mlp.weights)
        assert w[0] == v and np.array_equal(w[1:], w0[1:])
        layer = build(tree, jnp.float64).controller.basis_M.layers[0]
        assert float(layer.W[0, 0]) == v
