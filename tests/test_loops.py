"""The loop behind each base kind (``sim/loops.py``): every registered base kind names a loop,
and each loop's entries are what it declares, on every base kind that it runs (traced with
``jax.eval_shape``: the shapes and names of a lane's outcome, samples and demand, no compile)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest
from helpers import nested

from ara_jax.config.build import params_from_config
from ara_jax.config.free import FREE_TABLES, config_loop
from ara_jax.config.schema import resolve, sim_settings
from ara_jax.model.base import BASE_KINDS
from ara_jax.sim.loops import LOOPS, STATUS_KEYS, AbstractLoop, loop_of

KINDS = sorted(BASE_KINDS.keys())


def _tree(kind: str):
    flat = {"base.motion": kind, "plant.model": "physical", "sim.precision": "float64",
            "sim.t_final": 0.01, "sim.save_dt": 0.005, "sim.settle_time": 0.0}  # fmt: skip
    cfg = resolve(nested(flat))
    return cfg, params_from_config(cfg), sim_settings(cfg)


@pytest.mark.check
@pytest.mark.parametrize("kind", KINDS)
def test_every_base_kind_names_a_loop_and_its_tables(kind):
    cls = BASE_KINDS[kind]
    assert cls.loop in LOOPS and isinstance(LOOPS[cls.loop], AbstractLoop)
    assert set(cls.tables) <= set(FREE_TABLES)
    cfg, tree, _ = _tree(kind)
    assert loop_of(tree) is LOOPS[cls.loop] is config_loop(cfg)
    for name in FREE_TABLES:  # exactly the tables the kind declares are in its tree
        assert (getattr(tree, name) is not None) == (name in cls.tables), name


@pytest.mark.parametrize("kind", KINDS)
def test_each_loop_gives_the_entries_it_declares(kind):
    _, tree, settings = _tree(kind)
    loop = loop_of(tree)
    dtype = jnp.float64
    out = jax.eval_shape(lambda t: loop.outcome(t, settings, dtype), tree)
    out = out._asdict() if hasattr(out, "_asdict") else out
    # every declared metric and the status (a loop may carry more: the tuner's integrals)
    assert set(loop.metric_names) | set(STATUS_KEYS) <= set(out), sorted(out)
    samples = jax.eval_shape(lambda t: loop.samples(t, settings, dtype), tree)
    n = settings.n_save + 1
    assert all(v.shape[0] == n for v in samples.values()), {k: v.shape for k, v in samples.items()}
    assert "t" in samples and "tau" in samples
    demand, limit = jax.eval_shape(lambda t: loop.demand(t, settings, dtype), tree)
    assert demand.shape == limit.shape and demand.shape[0] >= 2


@pytest.mark.parametrize("name", sorted(LOOPS))
def test_each_loop_declares_a_sweep_group_width_the_plan_keeps(name):
    """A loop's ``group_lanes`` is what the sweep's plan cuts by: every piece a whole number of
    groups wide, every scenario of a chunk in exactly one piece, each in lane i mod g in every
    chunk, and no group more than the widest piece needs (63 scenarios in one group)."""
    import numpy as np

    from ara_jax.batch.run import _lanes, _plan

    g = LOOPS[name].group_lanes
    assert isinstance(g, int) and g > 0 and g % 8 == 0  # whole vectors of 8 float32 lanes
    for n, chunk, threads in [(130, 512, 2), (1000, 300, 1), (64, 64, 2), (7, 512, 2)]:
        plan = _plan(n, chunk, None, threads, g)
        assert plan.width % g == 0
        covered = sorted(i for start, size, _ in plan.pieces for i in range(start, start + size))
        assert covered == list(range(plan.chunk)), (n, chunk, threads)
        rows = np.arange(plan.chunk, dtype=float)[:, None]
        need = 0
        for c in range(plan.n_chunks):
            for start, size, _ in plan.pieces:
                first = c * plan.chunk + start
                lanes = _lanes(rows, start, size, first, plan.width, g)
                off = first % g
                assert lanes.shape[0] == plan.width and off + size <= plan.width
                np.testing.assert_array_equal(
                    lanes[off : off + size, 0], rows[start : start + size, 0]
                )
                need = max(need, off + size)
        assert plan.width - g < need, (n, chunk, threads, plan.width)
    assert _plan(min(63, g - 1), 512, None, 2, g).width == g


@pytest.mark.check
def test_each_loop_has_the_commands_run_feasibility_and_outputs():
    """The command reaches a loop only through its entries (app/run.py's run and feasibility
    check, app/outputs.py's figures, units and terminal table), one each per loop: a loop added
    without them fails here, not at a user's first ``simulate``."""
    from ara_jax.app import outputs, run

    for table in (run._RUNS, run._FEASIBILITY, outputs.LOOP_OUTPUTS):
        assert set(table) == set(LOOPS)
    for kind in KINDS:
        cfg, _, _ = _tree(kind)
        shown = outputs.loop_outputs(cfg)
        assert shown is outputs.LOOP_OUTPUTS[config_loop(cfg).name]
        assert shown.describe(cfg) and shown.label(cfg)
