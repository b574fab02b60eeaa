"""Contract tests over the controller kinds' registry (``CONTROLLER_KINDS``): every registered
kind, one parametrised test each, so a kind added without a test of its own is still checked.
Each kind builds from its declared defaults, runs jitted, ``vmap`` equals its single runs, its
loss has a finite gradient that reaches its own parameters, and its gains round-trip through
tuned.json (``ara-jax export``, then ``--gains``)."""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import make, scaled

from ara_jax.app.main import main
from ara_jax.config.load import load_config
from ara_jax.control.kinds import CONTROLLER_KINDS
from ara_jax.control.sign import SMOOTH_SIGNS
from ara_jax.sim.simulate import simulate_trajectory

KINDS = sorted(CONTROLLER_KINDS.keys())
#: 50 steps of 2e-4 s: the contract, not the control.
SHORT = {"sim.t_final": 0.01, "sim.save_dt": 0.005, "sim.settle_time": 0.005}


def _loss(metrics):
    return jnp.sum(metrics.te2_integral) + 1e-6 * jnp.sum(metrics.rms_torque**2)


@pytest.mark.extended
@pytest.mark.parametrize("kind", KINDS)
def test_every_controller_kind_jits_vmaps_and_differentiates(kind):
    _, sc, st = make({"controller.kind": kind, **SHORT})
    run = jax.jit(lambda s: simulate_trajectory(s, st, False).metrics)
    one = run(sc)
    assert np.all(np.isfinite(np.asarray(one.rms_error))), kind
    # vmap over two starts equals the two single runs
    other = eqx.tree_at(lambda s: s.q0, sc, sc.q0 + jnp.asarray([0.01, -0.02], sc.q0.dtype))
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), sc, other)
    many = jax.jit(jax.vmap(lambda s: simulate_trajectory(s, st, False).metrics))(both)
    for single, i in ((one, 0), (run(other), 1)):
        for name in ("rms_error", "rms_torque", "te2_integral"):
            np.testing.assert_allclose(
                np.asarray(getattr(many, name))[i], np.asarray(getattr(single, name)),
                rtol=1e-10, atol=1e-14, err_msg=f"{kind} {name}",
            )  # fmt: skip
    # a finite gradient, nonzero in the controller's own parameters where it has any that act
    g = jax.grad(lambda s: _loss(simulate_trajectory(s, st, False).metrics))(sc)
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(g) if np.size(x)]
    assert all(np.all(np.isfinite(x)) for x in leaves), kind
    ctrl = [np.asarray(x) for x in jax.tree_util.tree_leaves(g.controller) if np.size(x)]
    if not CONTROLLER_KINDS[kind].reads_clock:  # open loop drives by the clock alone
        assert any(np.any(x != 0) for x in ctrl), kind


@pytest.mark.parametrize("kind", KINDS)
def test_every_controller_kind_round_trips_through_tuned_json(kind, tmp_path, capsys):
    """``export`` writes every gain of the kind; a tuned.json with other values (each float
    1.25x) applied by ``--gains`` gives the config exactly those values, and exported again
    writes them back (the networks' block included)."""
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text(f'[controller]\nkind = "{kind}"\n')
    gains = tmp_path / "tuned.json"
    assert main(["export", str(cfg_path), "--out", str(gains)]) == 0
    doc = json.loads(gains.read_text())
    assert doc["controller"]["kind"] == kind
    other = {**doc, "controller": scaled(doc["controller"], 1.25)}
    (tmp_path / "other.json").write_text(json.dumps(other))
    cfg = load_config(str(cfg_path), (), str(tmp_path / "other.json"))
    # What --gains gives the config: every value of the file, but a sign's width only where the
    # sign is smooth (an exact sign never reads it: config/gains.py::apply_gains).
    expected = dict(other["controller"])
    if "sign_width" in expected and expected.get("sign") not in SMOOTH_SIGNS:
        expected["sign_width"] = doc["controller"]["sign_width"]
    flat = {k: v for k, v in expected.items() if k != "kind"}
    assert flat or CONTROLLER_KINDS[kind].reads_clock, kind  # open loop: no gains at all
    for k, v in flat.items():  # a block of its own (the networks') is checked by the export
        if not isinstance(v, dict):
            np.testing.assert_array_equal(np.asarray(cfg[f"controller.{k}"]), v, err_msg=k)
    again = tmp_path / "again.json"
    assert main(["export", str(cfg_path), "--gains", str(tmp_path / "other.json"),
                 "--out", str(again)]) == 0  # fmt: skip
    assert json.loads(again.read_text())["controller"] == expected
    capsys.readouterr()
