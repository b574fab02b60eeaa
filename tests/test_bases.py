"""Contract tests over the networks' basis kinds (``BASIS_KINDS``, control/basis.py): every
registered kind builds the three networks the adaptive laws need, bounded, and a kind registered
after the package's own is a choice of the configuration, round-trips through tuned.json and
runs in the closed loop (docs/howto_basis.md adds one the same way)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import make

from ara_jax import ConfigError
from ara_jax.config.gains import apply_gains, gains_from_config, validate_gains
from ara_jax.config.schema import resolve
from ara_jax.control.basis import BASIS_KINDS, RBF_INPUTS, AbstractCentredBasis
from ara_jax.sim.simulate import simulate

KINDS = sorted(BASIS_KINDS)


@pytest.mark.check
@pytest.mark.parametrize("kind", KINDS)
def test_every_basis_kind_builds_bounded_networks(kind):
    """The three networks with their inputs (q; [q; dq]; q), 7 nodes each at the defaults,
    every feature finite and in [-1, 1] (the bound the stability argument needs) over the state
    bounds and far outside them, and varying over the states."""
    _, sc, _ = make({"controller.rbf.basis": kind})
    g = np.linspace(-np.pi, np.pi, 7)
    for net, n_in in RBF_INPUTS.items():
        basis = getattr(sc.controller, f"basis_{net}")
        assert type(basis) is BASIS_KINDS[kind] and basis.inputs == n_in and basis.nodes == 7
        pts = np.stack(np.meshgrid(*[g] * n_in), -1).reshape(-1, n_in)
        pts = np.concatenate([pts, 1e3 * pts])
        xi = np.asarray(jax.vmap(basis)(jnp.asarray(pts)))
        assert xi.shape == (len(pts), 7) and np.all(np.isfinite(xi))
        assert np.all(np.abs(xi) <= 1.0) and np.ptp(xi) > 0.1
        # the list of scalars (the loop's form) is the vector (the features' form)
        one = basis.scalars(tuple(jnp.asarray(pts[3])))
        np.testing.assert_allclose(np.stack(one), xi[3], rtol=1e-12, atol=1e-15)


@pytest.mark.check
def test_the_gaussians_are_the_papers_with_their_mask():
    _, sc, _ = make({"controller.rbf.nodes": 5, "controller.rbf.width": 0.7})
    b = sc.controller.basis_C
    x = np.array([0.3, -0.2, 1.5, -4.0])
    c = np.asarray(b.centres)
    want = np.exp(-np.sum((x[:, None] - c) ** 2, axis=0) / (2 * 0.7**2))
    want[5:] = 0.0  # nodes 6 and 7 off
    np.testing.assert_allclose(np.asarray(b(jnp.asarray(x))), want, rtol=1e-14, atol=1e-300)


class CauchyBasis(AbstractCentredBasis):
    """A centred kind of the test's own: ``1 / (1 + d2 / (2 b^2))``."""

    kind = "cauchy_test"
    doc = "the test's"

    def profile(self, d2, width):
        return 1.0 / (1.0 + d2 / (2.0 * width * width))


@pytest.fixture
def cauchy():
    BASIS_KINDS.register(CauchyBasis)
    try:
        yield CauchyBasis
    finally:
        del BASIS_KINDS[CauchyBasis.kind]


def test_a_kind_registered_later_is_a_choice_and_round_trips(cauchy):
    """Registered after the configuration's schema was built, the kind is accepted, builds, runs
    (its features the test's formula), is named in tuned.json and comes back from it; a name
    not registered is refused naming the field and the kinds."""
    cfg, sc, st = make({"controller.rbf.basis": "cauchy_test", "controller.rbf.width": 0.5})
    b = sc.controller.basis_G
    assert type(b) is cauchy
    x = np.array([0.4, -0.9])
    d2 = np.sum((x[:, None] - np.asarray(b.centres)) ** 2, axis=0)
    np.testing.assert_allclose(np.asarray(b(jnp.asarray(x))), 1 / (1 + d2 / 0.5), rtol=1e-14)
    sol = simulate(sc, st)
    q = np.asarray(sol.trajectory.q)
    assert np.all(np.isfinite(q)) and np.max(np.abs(q)) < 1.0  # it tracked: |q_d| <= 0.3 rad
    doc = json.loads(json.dumps(gains_from_config(cfg)))
    validate_gains(doc)
    assert doc["controller"]["rbf"]["basis"] == "cauchy_test"
    back = resolve(apply_gains({}, doc))
    assert back["controller.rbf.basis"] == "cauchy_test"
    np.testing.assert_array_equal(back["controller.rbf.width_M"], cfg["controller.rbf.width_M"])
    # the paper's basis writes no name: its files are as they were
    plain = json.loads(json.dumps(gains_from_config(resolve({}))))
    assert "basis" not in plain["controller"]["rbf"]
    bad = json.loads(json.dumps(doc))
    bad["controller"]["rbf"]["basis"] = "cauchy_tset"
    with pytest.raises(ConfigError, match=r"controller\.rbf\.basis: expected one of .*"
                       r"'cauchy_test'\], got 'cauchy_tset'"):  # fmt: skip
        validate_gains(bad)
    with pytest.raises(ConfigError, match=r"controller\.rbf\.basis: expected one of "):
        resolve({"controller": {"rbf": {"basis": "cauchy_tset"}}})


def test_a_registered_name_is_taken_once(cauchy):
    with pytest.raises(ValueError, match="registered twice"):
        BASIS_KINDS.register(cauchy)
