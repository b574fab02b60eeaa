"""The typed parameter tree (ara_jax.sim.params): the one thing config hands down.

Every numeric key of a resolved config is a leaf at its path; accessors set leaves and elements;
the tree's structure (static fields, absent tables) is what a compiled program is keyed by; the
tuner's parameter transforms start from the tree's own values; and below config no code holds a
config key."""

import ast
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import nested

from ara_jax.config.build import accessor, build_scenario, params_from_config
from ara_jax.config.schema import numeric_keys, resolve
from ara_jax.sim.params import Accessor, apply_axes, build, cast
from ara_jax.tune.params import CentresParam, LogParam, LogScaleParam, SharedLogParam

RAWS = {
    "defaults": {},
    "robust": {"controller.kind": "robust"},
    "physical, hover, hardware": {
        "plant.model": "physical",
        "base.motion": "hover",
        "controller.model.model": "physical",
        "controller.control_rate_hz": 1000.0,
        "controller.anti_windup": "back_calculation",
        "controller.rbf.leakage": 0.01,
        "controller.rbf.nodes": 5,
        "actuator.tau_max": [200.0, 115.0],
        "sensor.q_noise_std": [1e-3, 1e-3],
    },
}


@pytest.mark.check
@pytest.mark.parametrize("name", list(RAWS))
def test_every_numeric_key_is_a_leaf_at_its_path(name):
    cfg = resolve(nested(RAWS[name]))
    tree = params_from_config(cfg)
    keys = [k for k in numeric_keys() if cfg.get(k) is not None]
    assert len(keys) > 20
    for k in keys:
        np.testing.assert_array_equal(np.asarray(accessor(k).get(tree)), np.asarray(cfg[k]))
    # and nothing else: the tree's leaves are exactly these values
    assert len(jax.tree_util.tree_leaves(tree)) == len(keys)


@pytest.mark.check
def test_a_kinds_tree_holds_its_own_fields_only():
    """Each controller kind's table is its own module: a robust controller's tree has no RBF
    leaf and no Kd, a PD controller's no Ki, K or mu, the adaptive one no calculated model."""
    ctrl = {k: params_from_config(resolve({"controller": {"kind": k}})).controller
            for k in ("robust", "adaptive_rbf", "pd", "computed_torque")}  # fmt: skip
    assert not hasattr(ctrl["robust"], "rbf") and not hasattr(ctrl["robust"], "Kd")
    assert len(jax.tree_util.tree_leaves(ctrl["robust"])) == 7  # Kp Ki K mu, 3 scalars
    assert all(not hasattr(ctrl["pd"], g) for g in ("Ki", "K", "mu", "rbf"))
    assert not hasattr(ctrl["adaptive_rbf"], "model_scale")
    assert len(jax.tree_util.tree_leaves(ctrl["adaptive_rbf"].rbf)) == 9  # 3 x (c, w, gamma)
    np.testing.assert_allclose(ctrl["pd"].Kd, 2 * np.sqrt(ctrl["pd"].Kp))  # its derived default


@pytest.mark.check
def test_structure_is_the_static_part():
    """Values leave the structure alone; a structural key (a sign's kind, a table's presence,
    the node count configured or not) changes it: the program is keyed by exactly this."""
    a = params_from_config(resolve({}))
    b = params_from_config(resolve({"plant": {"payload_mass": 1.5}, "controller": {"Kp": [5, 6]}}))
    structure = jax.tree_util.tree_structure
    assert structure(a) == structure(b)
    for raw in (
        {"controller": {"sign": "tanh"}},
        {"disturbance": {"sign": "sat"}},
        {"actuator": {"tau_max": [200.0, 115.0]}},
        {"controller": {"rbf": {"nodes": 5}}},
        {"controller": {"kind": "robust"}},
    ):
        assert structure(params_from_config(resolve(raw))) != structure(a), raw


@pytest.mark.check
def test_accessor_sets_a_leaf_or_one_element():
    tree = cast(params_from_config(resolve({})), np.float64)
    whole = accessor("disturbance.coulomb").set(tree, 7.0)
    np.testing.assert_array_equal(whole.disturbance.coulomb, [7.0, 7.0])
    one = accessor("plant.p", 2).set(tree, 0.25)
    p = np.asarray(tree.plant.p).copy()
    p[2] = 0.25
    np.testing.assert_array_equal(one.plant.p, p)
    node = accessor("controller.rbf.centres_C", 3).set(tree, -0.5)
    c = np.asarray(tree.controller.rbf.centres_C).copy()
    c[:, 3] = -0.5
    np.testing.assert_array_equal(node.controller.rbf.centres_C, c)
    # the original is untouched (a new tree), and the dtype is the leaf's
    assert float(tree.disturbance.coulomb[0]) == 25.0
    f32 = cast(tree, np.float32)
    assert accessor("plant.payload_mass").set(f32, 0.1).plant.payload_mass.dtype == jnp.float32


@pytest.mark.check
def test_axes_in_a_vmap_equal_the_config_built_by_hand():
    """A sweep's lane: the base tree with its axes set, built inside vmap, is the scenario of
    the config with those values (float64, exactly)."""
    cfg = resolve({"sim": {"precision": "float64"}})
    base = params_from_config(cfg)
    axes = ((accessor("plant.payload_mass"),), (accessor("controller.Kp", 1),))
    rows = jnp.asarray([[0.5, 40.0], [1.5, 70.0]])
    batch = jax.vmap(lambda r: build(apply_axes(base, axes, r), jnp.float64))(rows)
    for i, (m, kp) in enumerate(np.asarray(rows)):
        by_hand = build_scenario(
            resolve({"plant": {"payload_mass": m}, "controller": {"Kp": [90.0, kp]},
                     "sim": {"precision": "float64"}}), jnp.float64)  # fmt: skip
        lane = jax.tree_util.tree_map(lambda x: x[i], batch)
        for x, y in zip(jax.tree_util.tree_leaves(lane), jax.tree_util.tree_leaves(by_hand)):
            np.testing.assert_array_equal(x, y)


@pytest.mark.check
def test_tuned_parameters_start_at_the_trees_values():
    """Each transform's init, applied, gives the tree back (to rounding), and moves what it
    names: a log parameter by its factor, a centre scale every network's centres."""
    tree = cast(params_from_config(resolve({})), np.float64)
    nets = [accessor(f"controller.rbf.centres_{n}") for n in "MCG"]
    widths = [accessor(f"controller.rbf.width_{n}") for n in "MCG"]
    params = [
        LogParam("Kp", accessor("controller.Kp")),
        LogParam("gamma", accessor("controller.rbf.gamma_M"), mean=True),
        SharedLogParam("width", tuple(widths)),
        LogScaleParam("scale", tuple(nets)),
        CentresParam("c", accessor("controller.rbf.centres_G"), ordered=True),
    ]
    for p in params:
        back = p.apply(jnp.asarray(p.init(tree)), tree)
        for x, y in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(tree)):
            np.testing.assert_allclose(x, y, rtol=1e-14, atol=1e-14)
    kp = params[0].apply(jnp.asarray(params[0].init(tree)) + np.log(2.0), tree)
    np.testing.assert_allclose(kp.controller.Kp, 2 * np.asarray(tree.controller.Kp), rtol=1e-14)
    scaled = params[3].apply(jnp.asarray(np.log(0.5)), tree)
    for a in nets:
        np.testing.assert_allclose(a.get(scaled), 0.5 * np.asarray(a.get(tree)), rtol=1e-14)


def _strings(path: Path):
    """The string constants of a module but its docstrings (prose may name a key)."""
    tree = ast.parse(path.read_text())
    docs = {
        id(n.body[0].value)
        for n in ast.walk(tree)
        if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef))
        and n.body
        and isinstance(n.body[0], ast.Expr)
        and isinstance(n.body[0].value, ast.Constant)
    }
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            yield node.value


@pytest.mark.check
def test_no_config_key_below_config():
    """The batch and tune layers hold no "section.key" string of the configuration (they see
    the tree, accessors and arrays); the check finds one in config itself."""
    tables = ("plant", "controller", "disturbance", "base", "reference", "initial", "sim",
              "actuator", "sensor", "sweep", "tune")  # fmt: skip
    root = Path(__file__).resolve().parents[1] / "ara_jax"

    key = re.compile(rf"(?<![\w.])({'|'.join(tables)})\.[A-Za-z_]\w*")

    def keys_in(folder):
        return [(p.name, s) for p in (root / folder).rglob("*.py") for s in _strings(p)
                if key.search(s)]  # fmt: skip

    assert keys_in("batch") == []
    assert keys_in("tune") == []
    assert keys_in("config")  # the check would see one


def test_accessor_is_hashable_and_equal_by_value():
    assert Accessor(("plant", "p"), 2) == accessor("plant.p", 2)
    assert len({accessor("plant.p", 2), accessor("plant.p", 2), accessor("plant.p")}) == 2
