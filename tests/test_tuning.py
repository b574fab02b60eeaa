"""Tuning by gradient and CMA-ES, tuned.json (issue: tuning and exported gains)."""

import dataclasses
import hashlib
import json
import os
import shutil
import tomllib

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import THREE_NODES, assert_central_differences
from test_export_c import step_check

from ara_jax.app.main import main
from ara_jax.app.tune import tune
from ara_jax.app.tuning import evaluate
from ara_jax.config import load_config
from ara_jax.config.gains import apply_gains, gains_from_config, load_gains, write_gains
from ara_jax.config.schema import resolve
from ara_jax.config.tune import check_tune, make_problem, method_of, parse_tune, tuned_raw
from ara_jax.tune import tune as tune_mod
from ara_jax.tune.tune import _compiled, optimise

# Plain float32 where a test is not about precision (half the compile time of the default).
TUNE = """
[sim]
t_final = 1.0
settle_time = 0.5
save_dt = 0.01
precision = "float32"
[tune]
method = "gradient"
params = ["controller.rbf.width", "controller.rbf.centre_scale", "controller.rbf.gamma_M",
          "controller.rbf.gamma_C", "controller.rbf.gamma_G"]
learning_rate = 0.1
steps = 4
t_final = 0.5
checkpoint_every = 2
[tune.train]
mode = "random"
samples = 4
seed = 1
[tune.train.axes]
"plant.payload_mass" = { start = 0.0, stop = 2.0 }
"disturbance.coulomb" = { start = 15.0, stop = 35.0 }
[tune.validate]
mode = "random"
samples = 2
seed = 2
[tune.validate.axes]
"plant.payload_mass" = { start = 0.0, stop = 2.0 }
"disturbance.coulomb" = { start = 15.0, stop = 35.0 }
"""


def problem(text, **over):
    raw = tomllib.loads(text)
    for k, v in over.items():
        raw["tune"][k] = v
    return raw, parse_tune(raw, resolve(raw))


@pytest.mark.parametrize(
    "mode", ["forward", pytest.param("reverse", marks=[pytest.mark.long, pytest.mark.extended])]
)
def test_tuner_gradient_equals_finite_differences(mode):
    # float64, and a smooth friction sign too: the plant's own sgn(dq) is not differentiable.
    text = TUNE.replace('precision = "float32"', "x64 = true").replace(
        "t_final = 0.5", "t_final = 0.2"
    )
    text += "\n[disturbance]\nsign = 'tanh'\nsign_width = 0.2\n"
    text += f"\n[controller.rbf]\ncentres = {THREE_NODES['controller.rbf.centres']}\n"
    params = ["controller.rbf.width", "controller.rbf.gamma_M", "controller.Kp"]
    raw, spec = problem(text, params=params, gradient=mode, train_sign_width=0.2)
    prob = make_problem(raw, spec).problem
    prob.min_lanes = prob.min_lanes_gradient = 1  # 4 scenarios in 4 pieces, summed
    programs = tune_mod.Programs(threads=1)
    loss_j, vg_j, _ = _compiled(prob, programs=programs)
    train = prob.batches["train"]
    th = {k: jnp.asarray(v, jnp.float64) for k, v in prob.theta0.items()}
    val, g = vg_j(th, train)
    np.testing.assert_allclose(val, loss_j(th, train), rtol=1e-12)
    programs.threads = 3  # the same pieces on 3 threads: the same bits (issue 27)
    val3, g3 = vg_j(th, train)
    assert np.array_equal(val3, val) and all(np.array_equal(g3[k], g[k]) for k in g)
    assert set(g) == set(params)
    assert_central_differences(loss_j, g, th, train)


#: The two runs of TUNE's gradient tuning in one worker, one after the other: started together on
#: two workers, each compiled the same programs (19 s of compile each, cold); in one, the second
#: loads them from the persistent cache.
TUNE_RUNS = pytest.mark.xdist_group("tune_runs")


@pytest.mark.extended
@TUNE_RUNS
@pytest.mark.optimized
@pytest.mark.long
def test_short_run_lowers_loss_and_tuned_json_reproduces(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text(TUNE)
    out = tmp_path / "o"
    assert main(["tune", str(p), "--out", str(out)]) == 0
    hist = (out / "history.csv").read_text().splitlines()
    assert hist[0] == "step,train_loss,val_loss,grad_norm,wall_s,step_s,step_cpu_s"
    losses = [float(r.split(",")[1]) for r in hist[1:]]
    assert len(losses) == 4 and losses[-1] < losses[0]
    doc = load_gains(out / "tuned.json")
    for f in ("tuning.png", "before_after.png", "envelope.png"):
        assert (out / f).stat().st_size > 1000
    env = doc["envelope"]  # the training ranges, 5 x 5, against the config's own gains
    assert env["baseline"] == "config" and env["scenarios"] == 25 == env["compared"]
    assert [a["key"] for a in env["axes"]] == ["plant.payload_mass", "disturbance.coulomb"]
    assert 0 < env["joints"][0]["median"] < 10 and 0 <= env["worse_fraction"] <= 1
    raw = tomllib.loads(TUNE)
    spec = parse_tune(raw, resolve(raw))
    again = evaluate(apply_gains({k: v for k, v in raw.items() if k != "tune"}, doc), spec.validate)
    reported = doc["metrics"]["after"]["validate"]["rms_error_settled_mean"]
    np.testing.assert_allclose(again["rms_error_settled_mean"], reported, rtol=1e-6)
    t = doc["provenance"]["timing"]
    assert t["gradient_mode"] == "forward" and t["gradient_over_forward"] > 0
    # Every command takes --gains.
    assert (
        main(
            [
                "simulate",
                "--gains",
                str(out / "tuned.json"),
                "--set",
                "sim.t_final=0.2",
                "--set",
                "sim.settle_time=0.1",
                "--set",
                "sim.save_dt=0.01",
                "--set",
                "sim.precision=float32",
                "--out",
                str(tmp_path / "s"),
            ]
        )
        == 0
    )
    cfg = json.loads((tmp_path / "s" / "config.json").read_text())
    assert cfg["controller.rbf.width_M"] == doc["controller"]["rbf"]["M"]["widths"]
    # The round trip to the flight computer (issue 25): tuned.json -> export-c -> gcc -> the C
    # step against the JAX step of the tuned controller, step by step.
    if shutil.which("gcc"):
        c_dir = tmp_path / "c"
        assert main(["export-c", str(out / "tuned.json"), "--out", str(c_dir)]) == 0
        sha = hashlib.sha256((out / "tuned.json").read_bytes()).hexdigest()
        assert sha in (c_dir / "ara_controller.h").read_text()
        step_check(load_config(None, (), str(out / "tuned.json")), tmp_path / "check", 1000)


class Interrupted(Exception):
    """Raised from ``on_step``: the run stops there, as a killed one would."""


@pytest.mark.extended
@TUNE_RUNS
@pytest.mark.optimized
@pytest.mark.long
def test_resume_after_interruption_equals_uninterrupted(tmp_path, capsys):
    """Interrupted after step 3 of 4 with a checkpoint due every 2 steps: the interrupt writes
    the checkpoint of step 3 (the state is in memory), --resume continues from it and ends where
    the uninterrupted run does; --resume with no checkpoint says it starts from step 1; --resume
    on the finished run says so and leaves its files as they are."""
    text = TUNE.replace("steps = 4", "steps = 4\nseed = 3")
    p = tmp_path / "t.toml"
    p.write_text(text)
    full, part = tmp_path / "full", tmp_path / "part"
    raw = tomllib.loads(text)
    spec = parse_tune(raw, resolve(raw))
    # The three runs share their programs (a run and its resumption in one process), as the
    # command's runs share their compilation through the persistent cache.
    programs = tune_mod.Programs()
    said = []
    tune(raw, spec, full, resume=True, progress=said.append, programs=programs)
    assert any("no checkpoint.npz in" in s for s in said), said  # nothing to resume

    def stop_after_3(step):
        if step == 3:
            raise Interrupted(step)

    said = []
    with pytest.raises(Interrupted):
        tune(raw, spec, part, progress=said.append, on_step=stop_after_3, programs=programs)
    assert (part / "checkpoint.npz").exists() and not (part / "tuned.json").exists()
    assert any("interrupted after step 3" in s and "from step 4" in s for s in said), said
    said = []
    tune(raw, spec, part, resume=True, progress=said.append, programs=programs)
    assert any("resumed from step 3" in s for s in said), said
    assert programs.built == 1
    a = json.loads((full / "tuned.json").read_text())
    b = json.loads((part / "tuned.json").read_text())
    assert a["controller"] == b["controller"]
    ha = [r.split(",")[:4] for r in (full / "history.csv").read_text().splitlines()]
    hb = [r.split(",")[:4] for r in (part / "history.csv").read_text().splitlines()]
    assert ha == hb

    def files(d):  # the run's files (not the folder's .ara-jax mark)
        return {f.name: f.stat().st_mtime_ns for f in d.iterdir() if not f.name.startswith(".")}

    before = files(full)
    assert main(["tune", str(p), "--out", str(full), "--resume"]) == 0
    assert "already finished" in capsys.readouterr().err
    assert files(full) == before


@pytest.mark.extended
@pytest.mark.optimized
@pytest.mark.long
def test_cmaes_and_structure_search(tmp_path):
    """A structure search by CMA-ES, both node counts one batch: one program for both; the
    population's pieces on 1 and 3 threads give the same tuned.json bits (issue 27)."""
    pytest.importorskip("evosax")
    text = (
        TUNE.replace('method = "gradient"', 'method = "cmaes"\npopulation = 4').replace(
            "steps = 4", "steps = 2"
        )
        + "\n[tune.structure]\nnodes = [3, 5]\n"
    )
    raw = tomllib.loads(text)
    _, spec = check_tune(raw)
    programs = tune_mod.Programs(threads=3)
    tune(raw, spec, tmp_path / "o", progress=lambda s: None, programs=programs)
    programs.threads = 1
    tune(raw, spec, tmp_path / "one", progress=lambda s: None, programs=programs)
    doc = load_gains(tmp_path / "o" / "tuned.json")
    one = json.loads((tmp_path / "one" / "tuned.json").read_text())
    assert (
        json.loads((tmp_path / "o" / "tuned.json").read_text())["controller"] == one["controller"]
    )
    assert doc["provenance"]["timing"]["programs_built"] == 1  # one for every node count
    rows = (tmp_path / "o" / "structure.csv").read_text().splitlines()
    assert rows[0].startswith("nodes,best_val_loss") and len(rows) == 3
    doc = load_gains(tmp_path / "o" / "tuned.json")
    n = doc["controller"]["rbf"]["nodes"]
    assert n in (3, 5) and len(doc["controller"]["rbf"]["M"]["widths"]) == n
    assert (tmp_path / "o" / "structure.png").exists()


@pytest.mark.extended
@pytest.mark.long
@pytest.mark.parametrize(
    "method, mode",
    # CMA-ES's batch is the same vmap over node counts; make test has its structure search
    # through the CLI (test_cmaes_and_structure_search), the exact comparison runs under -m slow.
    # The batch is the same over either gradient mode; reverse mode's programs cost twice the
    # compile (tests/test_tuning.py's finite-difference check has both modes in make test).
    [
        ("gradient", "forward"),
        pytest.param("gradient", "reverse", marks=pytest.mark.slow),
        pytest.param("cmaes", "reverse", marks=pytest.mark.slow),
    ],
)
def test_batched_structure_search_equals_each_count_alone(method, mode, tmp_path):
    """Node counts tuned as one batch give each count's own run: same losses, same best gains."""
    if method == "cmaes":
        pytest.importorskip("evosax")
    text = TUNE.replace('precision = "float32"', "x64 = true").replace(
        "t_final = 0.5", "t_final = 0.2"
    )
    over = {"steps": 3, "method": method, "gradient": mode, "population": 4}
    raw, _ = problem(text + "\n[tune.structure]\nnodes = [3, 5]\n", **over)
    spec = parse_tune(raw, resolve(raw))
    probs = [make_problem(raw, spec, nodes=n).problem for n in spec.nodes]
    batched = tune_mod.Programs()  # the batched runs below share their programs
    together, timing = optimise(
        probs, *method_of(spec), None, False, lambda s: None, programs=batched
    )
    assert timing["problems_batched"] == 2
    for prob, (theta, hist, best) in zip(probs, together):
        # Each count alone builds its own programs from its own problem (nothing shared that
        # could carry another count's values).
        ((theta1, hist1, best1),), _ = optimise(
            [prob], *method_of(spec), None, False, lambda s: None
        )
        for key in ("train_loss", "val_loss", "grad_norm"):
            np.testing.assert_allclose(
                [h[key] for h in hist], [h[key] for h in hist1], rtol=1e-9, equal_nan=True
            )
        np.testing.assert_allclose(best, best1, rtol=1e-9)
        for k in theta:
            np.testing.assert_allclose(theta[k], theta1[k], rtol=1e-9, atol=1e-12)
    # The two counts did differ: the test would not pass with one run copied twice.
    assert together[0][2] != together[1][2]
    if method == "gradient":  # resume the batch: 2 steps, then on to 3 = 3 steps at once
        spec2 = dataclasses.replace(spec, steps=2)
        short = [make_problem(raw, spec2, nodes=n).problem for n in spec.nodes]
        optimise(short, *method_of(spec2), tmp_path, False, lambda s: None, programs=batched)
        said = []
        resumed, _ = optimise(
            probs, *method_of(spec), tmp_path, True, said.append, programs=batched
        )
        assert "resumed from step 2" in said
        for (th_a, h_a, b_a), (th_b, h_b, b_b) in zip(together, resumed):
            assert [h["val_loss"] for h in h_a] == [h["val_loss"] for h in h_b] and b_a == b_b
            assert all(np.array_equal(th_a[k], th_b[k]) for k in th_a)


@pytest.mark.check
def test_export_then_gains_roundtrip(tmp_path):
    out = tmp_path / "g.json"
    assert main(["export", "--set", "controller.Kp=[50.0, 60.0]", "--out", str(out)]) == 0
    doc = load_gains(out)
    assert doc["controller"]["Kp"] == [50.0, 60.0]
    assert doc["controller"]["rbf"]["M"]["centres"][0] == [-1.3, -1.2, -0.6, 0.0, 0.6, 1.1, 1.6]
    cfg = resolve(apply_gains({}, doc))
    assert list(cfg["controller.Kp"]) == [50.0, 60.0]


def test_export_then_gains_says_nothing_the_user_did_not_cause(tmp_path, capsys):
    """A round trip export -> --gains prints no notice: tuned.json holds the sign's width even
    for an exact sign (which reads none), and it is not written into the config then; a smooth
    sign's width is applied."""
    out = tmp_path / "g.json"
    assert main(["export", "experiments/configs/paper_7_2.toml", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["export", "--gains", str(out)]) == 0
    assert "notice" not in capsys.readouterr().err
    doc = load_gains(out)
    assert "sign_width" in doc["controller"] and doc["controller"]["sign"] == "exact"
    assert "sign_width" not in apply_gains({}, doc)["controller"]
    doc["controller"].update(sign="tanh", sign_width=0.2)
    assert resolve(apply_gains({}, doc))["controller.sign_width"] == 0.2


def _good(tmp_path):
    out = tmp_path / "g.json"
    assert main(["export", "--out", str(out)]) == 0
    return json.loads(out.read_text())


BAD_GAINS = [
    (lambda d: d.pop("provenance"), "provenance: missing field"),
    (lambda d: d.update(extra=1), "extra: unknown field"),
    (lambda d: d["controller"].pop("Kp"), "controller.Kp: missing field"),
    (lambda d: d["controller"].update(Kq=[1, 2]), "controller.Kq: unknown field"),
    (lambda d: d["controller"].update(Kp=[1.0, 2.0, 3.0]), "controller.Kp: expected 2 numbers"),
    (lambda d: d["controller"].update(K=[1.0, float("nan")]), "controller.K: expected finite"),
    (lambda d: d["controller"].update(mu=[0.0, 3.0]), "controller.mu: expected values > 0"),
    (lambda d: d["controller"]["rbf"]["C"].update(widths=[1.0] * 7 + [-1.0]), "rbf.C.widths"),
    (
        lambda d: d["controller"]["rbf"]["G"].update(widths=[0.0] * 7),
        "rbf.G.widths: expected values > 0",
    ),
    (lambda d: d["controller"]["rbf"]["M"]["centres"].pop(), "rbf.M.centres"),
    (lambda d: d.update(version=2), "version: 2 is newer"),
    (lambda d: d.update(schema="other"), "schema: expected"),
    (lambda d: d["controller"].update(kind="fuzzy"), "controller.kind"),
]


@pytest.mark.check
@pytest.mark.parametrize("mutate,expect", BAD_GAINS)
def test_malformed_tuned_json_exits_2(tmp_path, capsys, mutate, expect):
    doc = _good(tmp_path)
    mutate(doc)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc).replace("NaN", "NaN"))
    capsys.readouterr()
    assert main(["simulate", "--gains", str(bad), "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert expect in err, err
    assert not (tmp_path / "s").exists()


@pytest.mark.check
@pytest.mark.parametrize(
    "line,expect",
    [
        ('params = ["controller.rbf.widht"]', "did you mean controller.rbf.width"),
        ('method = "sgd"', "tune.method"),
        ("steps = 0", "tune.steps"),
        ('optimizer = "nonexistent"', "tune.optimizer"),
        ("learning_rate = -1.0", "tune.learning_rate"),
        ("stepz = 3", "tune.stepz: unknown key"),
    ],
)
def test_bad_tune_spec_exits_2(tmp_path, capsys, line, expect):
    key = line.split(" =")[0]
    text = "\n".join(r for r in TUNE.splitlines() if not r.startswith(key + " ="))
    text = text.replace("[tune]\n", f"[tune]\n{line}\n")
    if key == "params":
        text = text.replace('          "controller.rbf.gamma_C", "controller.rbf.gamma_G"]\n', "")
    p = tmp_path / "t.toml"
    p.write_text(text)
    assert main(["tune", str(p), "--out", str(tmp_path / "o")]) == 2
    assert expect in capsys.readouterr().err


@pytest.mark.check
def test_overlapping_sets_refused(tmp_path, capsys):
    p = tmp_path / "t.toml"
    p.write_text(TUNE.replace("seed = 2", "seed = 1").replace("samples = 2", "samples = 4"))
    assert main(["tune", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "disjoint" in capsys.readouterr().err


@pytest.mark.check
@pytest.mark.parametrize(
    "table,expect",
    [
        ('nodes = [3, 5]\nbatched = "yes"', "tune.structure.batched: expected true or false"),
        ("nodes = [0, 5]", "tune.structure.nodes: expected a list of integers >= 1"),
        ("nodes = [3]\nnodez = 2", "tune.structure: expected a table"),
    ],
)
def test_bad_structure_table_exits_2(tmp_path, capsys, table, expect):
    p = tmp_path / "t.toml"
    p.write_text(TUNE + f"\n[tune.structure]\n{table}\n")
    assert main(["tune", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert expect in err and len(err.strip().splitlines()) == 1, err


def test_structure_winner_below_the_maximum_exports_its_nodes(tmp_path):
    """A structure search whose best count is not the largest: widths and centres of the
    padded maximum are cut to the active nodes, and the document loads back."""
    raw, _ = problem(TUNE + "\n[tune.structure]\nnodes = [3, 5]\n")
    spec = parse_tune(raw, resolve(raw))
    setup = make_problem(raw, spec, nodes=3)
    doc = gains_from_config(resolve(tuned_raw(setup, setup.problem.theta0)))
    rbf = doc["controller"]["rbf"]
    assert rbf["nodes"] == 3
    for net in "MCG":
        assert len(rbf[net]["widths"]) == 3 and all(len(r) == 3 for r in rbf[net]["centres"])
    write_gains(tmp_path / "g.json", doc)
    assert load_gains(tmp_path / "g.json")["controller"]["rbf"] == rbf


@pytest.mark.check
def test_gradient_strategies_resolve_by_the_measured_crossovers():
    """tune.gradient names strategy objects; 'auto' resolves by the number of parameters and
    of scenarios evaluated together: forward for 3 parameters on 4 scenarios, reverse once
    the node counts batched make the set large, and the adjoint a reverse mode uses is its
    own (two programs, not one)."""
    from ara_jax.sim import CheckpointAdjoint
    from ara_jax.tune.tune import AutoGradient, ForwardGradient, ReverseGradient

    raw, spec = problem(TUNE, params=["controller.Kp", "controller.rbf.width"])
    prob = make_problem(raw, spec).problem
    assert isinstance(prob.gradient, AutoGradient)
    assert isinstance(prob.gradient.resolve(prob), ForwardGradient)
    assert isinstance(prob.gradient.resolve(prob, n_stacked=100), ReverseGradient)
    raw, spec = problem(TUNE, gradient="reverse")
    assert make_problem(raw, spec).problem.gradient == ReverseGradient()
    assert ReverseGradient() != ReverseGradient(CheckpointAdjoint())


def test_a_scenario_of_a_seed_axis_resolves():
    """The before/after figure sets the first validation scenario's values into the config: an
    integer key's (``sensor.seed``) as an integer (a float failed the config's check after the
    whole tuning had run)."""
    from ara_jax.app.tune import scenario_raw
    from ara_jax.config.sweep import Axis

    raw = {"controller": {"control_rate_hz": 1000.0}, "sensor": {"q_noise_std": [1e-4, 1e-4]}}
    axes = (Axis("sensor.seed", values=(11.0, 12.0)), Axis("plant.payload_mass", 0.0, 1.0, 2))
    from ara_jax.config.schema import resolve

    one = scenario_raw(raw, axes, np.array([11.0, 0.5]))
    assert one["sensor"]["seed"] == 11 and isinstance(one["sensor"]["seed"], int)
    cfg = resolve(one)  # a float 11.0 failed here: "expected an integer >= 0"
    assert cfg["sensor.seed"] == 11 and cfg["plant.payload_mass"] == 0.5


def test_a_cmaes_run_compiles_what_its_steps_evaluate_and_no_other(tmp_path):
    """Before its loop the tuner compiles and times what a step evaluates (a CMA-ES run: its
    population's losses, in the shapes and dtypes step 1 gives them), and nothing a step does
    not run: the single candidate's loss over the training set (17-32 s of the demo's tuning
    run, cold, for a program no step ran)."""
    pytest.importorskip("evosax")
    import types

    import jax
    from jax.flatten_util import ravel_pytree

    from ara_jax.tune.loop import _compile_and_time
    from ara_jax.tune.methods import CMAESMethod, Stack

    calls = []

    def record(name):
        def fn(theta, train):
            leaves = jax.tree_util.tree_leaves(theta)
            calls.append((name, tuple((x.shape, x.dtype, x.weak_type) for x in leaves)))
            return jnp.sum(leaves[0] ** 2, axis=-1)  # (K, P) for the population

        return fn

    theta0 = {"a": jnp.zeros((1, 3), jnp.float32)}
    unravel = ravel_pytree({"a": jnp.zeros(3, jnp.float32)})[1]
    ravel_k = jax.vmap(lambda t: ravel_pytree(t)[0])
    stack = Stack(1, record("loss"), record("value_and_grad"), record("population"), theta0,
                  ravel_k(theta0), unravel, ravel_k, jax.vmap(unravel))  # fmt: skip
    first = types.SimpleNamespace(settings=types.SimpleNamespace(n_steps=10))
    method = CMAESMethod(population=4, sigma=0.3, seed=0)
    aux, state, timing = _compile_and_time(first, method, stack, None, lambda s: None)
    assert [c[0] for c in calls] == ["population", "population"]  # compiled + run, then run
    assert timing["compile_forward_s"] > 0 and timing["forward_s"] > 0
    method.step(aux, state, stack, None)
    assert calls[-1] == calls[0]  # step 1: the same shapes, dtypes and weak types
    assert calls[0][1][0][0] == (1, 4, 3)


def test_cmaes_samples_the_same_whatever_the_process_did_before():
    """evosax makes its distribution in JAX's default float type, so a script that had not
    turned 64-bit mode on sampled another population than the command (step 1's losses 10%
    apart on the demo's run): CMA-ES's start turns it on. Fresh processes, the mode off and on
    from their start: the same dtypes and the same first generation, bit for bit."""
    pytest.importorskip("evosax")
    import subprocess
    import sys

    code = """
import jax, jax.numpy as jnp, numpy as np
from jax.flatten_util import ravel_pytree
from ara_jax.tune.methods import CMAESMethod, Stack
theta0 = {"a": jnp.zeros((1, 3), jnp.float32)}
unravel = ravel_pytree({"a": jnp.zeros(3, jnp.float32)})[1]
ravel_k = jax.vmap(lambda t: ravel_pytree(t)[0])
stack = Stack(1, None, None, None, theta0, ravel_k(theta0), unravel, ravel_k, jax.vmap(unravel))
(es_params, ask, _, _), (es_state, key) = CMAESMethod(population=4).init(stack)
pop, _ = ask(key, es_state, es_params)
print(es_state.mean.dtype, pop.dtype, np.asarray(pop).tobytes().hex())
"""
    runs = []
    for x64 in ("0", "1"):
        env = {**os.environ, "JAX_ENABLE_X64": x64}
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             env=env)  # fmt: skip
        assert out.returncode == 0, out.stderr[-2000:]
        runs.append(out.stdout.split())
    assert runs[0] == runs[1] and runs[0][1] == "float64"


@pytest.mark.parametrize("n_val", [3, 8, 13])
def test_cmaes_validates_with_the_population_program(n_val):
    """CMA-ES's validation loss of its candidate comes from the population's program (the
    candidate in every slot, the validation sets cut as the training sets are): equal to the
    loss's program on the candidate, for validation sets smaller than, as large as and larger
    than the training sets, with K = 2 problems stacked; and one compiled piece program serves
    both (the loss of a single candidate was a second program, 4-5 s of the demo's tuning)."""
    import jax

    from ara_jax.tune.methods import CMAESMethod, Stack
    from ara_jax.tune.pieces import Programs, _lift, _piecewise

    K, P, n_train = 2, 4, 8

    traces = []

    def losses(theta, batch):  # (b,): a scenario's loss, as a problem's losses_fn gives
        traces.append(jax.tree_util.tree_leaves(batch)[0].shape)  # once a program traced
        return jnp.sum((batch["x"] - theta["a"][None, :]) ** 2, axis=1) * batch["w"]

    agg = jnp.mean
    raw = {"losses": losses, "population": jax.vmap(losses, in_axes=(0, None)), "agg": agg,
           "agg_population": jax.vmap(agg)}  # fmt: skip
    one_arg = ("agg", "agg_population")
    jit = {n: _lift(f, (0,) if n in one_arg else (0, 0), K) for n, f in raw.items()}
    jit["scenario_vg"] = jit["agg_vg"] = None
    loss, vg, population = _piecewise(jit, (8, 8, 16), True, Programs(2))
    rng = np.random.default_rng(0)

    def batch(n):
        return {"x": rng.normal(size=(K, n, 3)), "w": rng.uniform(1, 2, size=(K, n))}

    train, val = batch(n_train), batch(n_val)
    theta0 = {"a": jnp.asarray(rng.normal(size=(K, 3)))}
    stack = Stack(K, loss, vg, population, theta0, None, None, None, None)
    pop = {"a": jnp.asarray(rng.normal(size=(K, P, 3)))}
    expected = loss(theta0, val)  # the loss's program: the candidate alone
    traces.clear()
    population(pop, train)  # a step's evaluation
    got = CMAESMethod(population=P).validation(None, stack, theta0, val, train)
    assert got.shape == (K,)
    np.testing.assert_allclose(got, expected, rtol=1e-13)
    assert traces == [(1,)]  # the step's piece program (one scenario a piece), traced once


def test_cmaes_state_starts_in_the_types_its_steps_give_it():
    """CMA-ES's initial state has the dtypes and weak types of the state after a generation
    (evosax starts the mean in the parameters' float32 and its scalars weakly typed, tell
    returns float64): so the first generation's ask and tell compile the programs every later
    generation runs, once each, and the state after two generations is what evosax's own start
    gives, bit for bit."""
    pytest.importorskip("evosax")
    import jax
    from evosax.algorithms import CMA_ES
    from jax.flatten_util import ravel_pytree

    from ara_jax.tune.methods import CMAESMethod, Stack

    theta0 = {"a": jnp.linspace(0.1, 0.5, 6, dtype=jnp.float32)[None]}
    unravel = ravel_pytree({"a": theta0["a"][0]})[1]
    ravel_k = jax.vmap(lambda t: ravel_pytree(t)[0])
    stack = Stack(1, None, None, None, theta0, ravel_k(theta0), unravel, ravel_k, jax.vmap(unravel))
    method = CMAESMethod(population=4, sigma=0.3, seed=0)
    (es_params, ask, tell, _), (es_state, key) = method.init(stack)

    def kinds(s):
        # a program's view of each leaf (a NumPy array is never weakly typed)
        return [
            (x.dtype, getattr(x, "weak_type", False), x.shape) for x in jax.tree_util.tree_leaves(s)
        ]

    def generations(state, key, n):
        for _ in range(n):
            key, ka, kt = jax.random.split(key, 3)
            pop, state = ask(ka, state, es_params)
            fit = jnp.sum((pop - 0.3) ** 2, axis=-1).astype(jnp.float32)
            state, _ = tell(kt, pop, fit, state, es_params)
        return state

    after = generations(es_state, key, 1)
    assert kinds(es_state) == kinds(after)
    # evosax's own start (the state as init gives it), the same key and parameters
    es = CMA_ES(population_size=4, solution=stack.flat0[0])
    own = jax.vmap(es.init, in_axes=(None, 0, None))(
        jax.random.split(jax.random.key(0))[1], stack.flat0, es_params
    )
    assert kinds(own) != kinds(after)  # what the cast is for
    for a, b in zip(*(jax.tree_util.tree_leaves(generations(s, key, 2)) for s in (es_state, own))):
        np.testing.assert_array_equal(a, b)


def test_cmaes_default_params_are_evosax_own():
    """The tuner computes evosax's default parameters as one program: every leaf's value and
    dtype are those evosax's op-by-op property gives, its Python floats weakly typed float64
    (what a jitted ask or tell receives for them), for populations of 4, 7 and 16."""
    pytest.importorskip("evosax")
    import jax
    from evosax.algorithms import CMA_ES

    from ara_jax.tune.methods import _default_params

    for n in (4, 7, 16):
        es = CMA_ES(population_size=n, solution=jnp.zeros(9, jnp.float32))
        own, ours = es.default_params, _default_params(es)
        assert jax.tree_util.tree_structure(own) == jax.tree_util.tree_structure(ours)
        for a, b in zip(jax.tree_util.tree_leaves(own), jax.tree_util.tree_leaves(ours)):
            a_arr = jnp.asarray(a)
            assert b.dtype == a_arr.dtype and b.weak_type == (a_arr.weak_type or type(a) is float)
            np.testing.assert_array_equal(np.asarray(b), np.asarray(a))


def test_lifted_program_takes_its_axis_in_numpy_and_keeps_types():
    """A K = 1 program's problems' axis is taken and given back in NumPy where that is the same
    argument (no program compiled for it), and left to JAX where it is not: a weakly typed
    value keeps its weak type, a PRNG key stays a key, and under a trace it is traced."""
    import jax

    from ara_jax.tune.pieces import _lift

    seen = []

    def fn(a, w, key):
        seen.append((a.dtype, a.weak_type, w.weak_type, jax.dtypes.issubdtype(
            key.dtype, jax.dtypes.prng_key)))  # fmt: skip
        return a * 2.0, w + 1.0

    lifted = _lift(fn, (0, 0, None), 1)
    a = jnp.arange(6.0, dtype=jnp.float32).reshape(1, 6)
    w = jnp.asarray(3.0)[None] * 1  # a weakly typed float
    assert w.weak_type
    out_a, out_w = lifted(a, w, jax.random.key(0))
    assert isinstance(out_a, np.ndarray) and out_a.shape == (1, 6) and out_a.dtype == np.float32
    np.testing.assert_array_equal(out_a, 2.0 * np.arange(6.0, dtype=np.float32)[None])
    assert isinstance(out_w, jax.Array) and out_w.weak_type and out_w.shape == (1,)
    assert seen[-1] == (jnp.float32, False, True, True)
    traced = jax.jit(lambda a, w: lifted(a, w, jax.random.key(0))[0])(a, w)  # tracers pass through
    np.testing.assert_array_equal(np.asarray(traced), out_a)
