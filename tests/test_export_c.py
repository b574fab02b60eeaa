"""The sampled controller as C99 (issue 25): it compiles cleanly, and step by step it returns
the JAX controller's torques and state."""

import ctypes
import shutil
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ara_jax.app.export_c import controller_step, generate_c, write_c
from ara_jax.app.main import main
from ara_jax.config import build_scenario, load_config
from ara_jax.sim.closed_loop import plant_acceleration, prepare

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

FIELDS = ("q", "dq", "q_d", "dq_d", "ddq_d")
ACTUATED = "experiments/tune_actuated.toml"  # torque limits, anti-windup, leakage, 1 kHz
TUNED = "experiments/tuned/tune_actuated.json"  # its tuned.json (docs/tuning.md#actuated)


def closed_loop(cfg, dtype, n, Tc=1e-3, sub=5):
    """The JAX step closing the loop on the plant (RK4, ``sub`` steps a sample, the torque held):
    what the controller saw and returned at each of ``n`` samples."""
    step = controller_step(cfg, dtype)
    sc = prepare(build_scenario(cfg, dtype))
    Tc, h = jnp.asarray(Tc, dtype), jnp.asarray(Tc / sub, dtype)

    def f(x, t, tau):
        a = plant_acceleration(sc, t, (x[0], x[1]), (x[2], x[3]), (tau[0], tau[1]))
        return jnp.stack([x[2], x[3], a[0], a[1]])

    def body(carry, k):
        s, prev, x = carry
        t = k.astype(dtype) * Tc
        ref = [jnp.stack(r) for r in sc.reference.scalars(t)]
        tau, s = step.fn(s, prev, x[:2], x[2:], *ref, Tc)
        prev = tau
        seen = (x[:2], x[2:], *ref)
        for i in range(sub):
            ti = t + i * h
            k1 = f(x, ti, tau)
            k2 = f(x + h / 2 * k1, ti + h / 2, tau)
            k3 = f(x + h / 2 * k2, ti + h / 2, tau)
            k4 = f(x + h * k3, ti + h, tau)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return (s, prev, x), (seen, tau, s)

    x0 = jnp.concatenate([sc.q0, sc.dq0]).astype(dtype)
    init = (jnp.asarray(step.s0, dtype), jnp.zeros(2, dtype), x0)
    _, out = jax.jit(lambda c: jax.lax.scan(body, c, jnp.arange(n)))(init)
    return step, jax.tree_util.tree_map(np.asarray, out)


def compile_lib(tmp_path, gen, double):
    write_c(tmp_path, gen)
    for opt in ("-O0", "-O2"):
        cmd = ["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", opt, "-c"]
        r = subprocess.run(
            [*cmd, str(tmp_path / "ara_controller.c"), "-o", str(tmp_path / f"a{opt}.o")],
            capture_output=True, text=True,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
    lib = tmp_path / "libara.so"
    subprocess.run(
        ["gcc", "-std=c99", "-O2", "-shared", "-fPIC", str(tmp_path / "ara_controller.c"),
         "-o", str(lib), "-lm"], check=True,
    )  # fmt: skip
    return ctypes.CDLL(str(lib))


def c_structs(n_state, double):
    """``(real, state, inputs, outputs)``: ctypes' picture of ara_controller.h's structs."""
    R = ctypes.c_double if double else ctypes.c_float

    class State(ctypes.Structure):
        _fields_ = [("s", R * max(n_state, 1)), ("u_prev", R * 2)]

    class Inputs(ctypes.Structure):
        _fields_ = [(f, R * 2) for f in FIELDS]

    class Outputs(ctypes.Structure):
        _fields_ = [("tau", R * 2)]

    return R, State(), Inputs(), Outputs()


def c_run(lib, n_state, seen, Tc, double):
    R, st, inp, out = c_structs(n_state, double)
    lib.ara_init(ctypes.byref(st))
    taus, states = [], []
    for k in range(seen[0].shape[0]):
        for f, a in zip(FIELDS, seen):
            getattr(inp, f)[:] = [float(a[k, 0]), float(a[k, 1])]
        lib.ara_step(ctypes.byref(st), ctypes.byref(inp), R(Tc), ctypes.byref(out))
        taus.append(out.tau[:])
        states.append(st.s[:n_state])
    return np.asarray(taus), np.asarray(states).reshape(len(states), n_state)


@pytest.mark.parametrize(
    "config, sets, double, n",
    [
        (ACTUATED, [], False, 10_000),  # 10 s at 1 kHz, float32 on both sides
        (ACTUATED, ["gains=" + TUNED], False, 10_000),  # the study's tuned gains (3 nodes)
        (None, [], False, 10_000),  # case 7.2 as the paper runs it (no limits)
        (ACTUATED, [], True, 3_000),  # double precision
        (None, ["controller.kind=robust"], False, 2_000),
        (None, ["controller.kind=pid"], False, 2_000),
        (None, ["controller.kind=computed_torque", "controller.sign=tanh"], False, 2_000),
        (  # 3 nodes, the sat sign, conditional anti-windup, a rate limit on the command
            None,
            [
                "controller.rbf.centres=[-1.2, 0.0, 1.2]",
                "controller.sign=sat",
                "controller.anti_windup=conditional",
                "controller.control_rate_hz=1000.0",
                "actuator.tau_max=[200.0, 115.0]",
                "actuator.rate_max=[2e4, 2e4]",
            ],
            False,
            2_000,
        ),  # fmt: skip
        # a learned basis (issue 26): the matrix products unrolled, tanh layers, sigmoid outputs
        (None, ["controller.rbf.basis=mlp", "controller.mlp.hidden=[8, 8]"], False, 2_000),
        (  # silu (x times the logistic) and a tanh output, in double
            None,
            [
                "controller.rbf.basis=mlp",
                "controller.mlp.hidden=[6]",
                "controller.mlp.activation=silu",
                "controller.mlp.output=tanh",
            ],
            True,
            1_000,
        ),  # fmt: skip
    ],
)
def test_c_step_equals_the_jax_step(tmp_path, config, sets, double, n):
    """Fed what the JAX controller saw along its closed loop, the C step returns its torques
    within 1e-5 relative (1e-4 N m near zero) and its state within 1e-5 of each field's size
    (the largest it has been so far), at every step; in double precision within 1e-12."""
    gains = [x.split("=", 1)[1] for x in sets if x.startswith("gains=")]
    sets = [x for x in sets if not x.startswith("gains=")]
    step_check(load_config(config, sets, gains[0] if gains else None), tmp_path, n, double)


def step_check(cfg, tmp_path, n, double=False):
    """The C step of ``cfg``'s controller against the JAX step along ``n`` samples of its
    closed loop (the tolerances of :func:`test_c_step_equals_the_jax_step`)."""
    dtype = jnp.float64 if double else jnp.float32
    step, (seen, tau_j, s_j) = closed_loop(cfg, dtype, n)
    gen = generate_c(cfg, double)
    lib = compile_lib(tmp_path, gen, double)
    tau_c, s_c = c_run(lib, gen["state_size"], seen, 1e-3, double)
    rel, absolute = (1e-12, 1e-10) if double else (1e-5, 1e-4)
    assert np.all(np.abs(tau_c - tau_j) <= rel * np.abs(tau_j) + absolute)
    assert np.max(np.abs(tau_j)) > 10.0  # the loop did work: the check is not of zeros
    for name, off, k in gen["fields"]:
        part_c, part_j = s_c[:, off : off + k], s_j[:, off : off + k]
        # relative to the size the field has reached so far (an integral through zero)
        scale = np.maximum.accumulate(np.max(np.abs(part_j), axis=1, keepdims=True), axis=0)
        assert np.all(np.abs(part_c - part_j) <= rel * scale + 1e-30), name


def test_export_c_command_and_refusals(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["export-c", ACTUATED, "--out", str(out)]) == 0
    h = (out / "ara_controller.h").read_text()
    assert "sha256" in h and "ARA_STATE_SIZE 72" in h
    c = (out / "ara_controller.c").read_text()
    assert "malloc" not in c and "static" not in c  # no heap, no global state
    # the one libm calls are the Gaussians' expf (7 nodes x 3 networks)
    assert c.count("expf(") == 21 and "sinf(" not in c
    assert main(["export-c", ACTUATED, "--out", str(out)]) == 0  # its own folder: rewritten
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("the user's")
    capsys.readouterr()
    assert main(["export-c", ACTUATED, "--out", str(mine)]) == 2  # a folder of the user's
    assert "--force" in capsys.readouterr().err
    assert not (mine / "ara_controller.c").exists()
    for sets, expect in (
        (["controller.kind=open_loop"], "drives the arm by the clock"),
        (["base.motion=free"], "base.motion"),
        (["controller.kind=nope"], "controller.kind"),
    ):
        argv = ["export-c", "--out", str(tmp_path / "x")]
        for s in sets:
            argv += ["--set", s]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expect in err[0], err


def loop_metrics(q, qd, tau, settle):
    """Settled RMS error per joint (rad), max |e| (rad), RMS torque (N m) of a sampled run."""
    e = qd - q
    return np.concatenate(
        [np.sqrt(np.mean(e[settle:] ** 2, axis=0)), np.max(np.abs(e), axis=0),
         np.sqrt(np.mean(tau**2, axis=0))]
    )  # fmt: skip


def test_c_controller_closing_the_loop_gives_the_jax_metrics(tmp_path):
    """The C step (ctypes) closing the loop on the project's plant (the same RK4 steps as the
    JAX loop, jitted) for 10 s at 1 kHz on the actuated study's plant: the settled RMS error,
    the worst error and the RMS torque equal the JAX closed loop's within 0.1%."""
    cfg = load_config(ACTUATED, [])
    dtype, n, Tc, sub = jnp.float32, 10_000, 1e-3, 5
    _, ((q_j, _, qd_j, _, _), tau_j, _) = closed_loop(cfg, dtype, n, Tc, sub)
    gen = generate_c(cfg, False)
    lib = compile_lib(tmp_path, gen, False)
    sc = prepare(build_scenario(cfg, dtype))
    h = jnp.asarray(Tc / sub, dtype)

    @jax.jit
    def plant_and_ref(x, k, tau):
        t = k.astype(dtype) * jnp.asarray(Tc, dtype)

        def f(x, t):
            a = plant_acceleration(sc, t, (x[0], x[1]), (x[2], x[3]), (tau[0], tau[1]))
            return jnp.stack([x[2], x[3], a[0], a[1]])

        for i in range(sub):
            ti = t + i * h
            k1 = f(x, ti)
            k2 = f(x + h / 2 * k1, ti + h / 2)
            k3 = f(x + h / 2 * k2, ti + h / 2)
            k4 = f(x + h * k3, ti + h)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x, jnp.stack([jnp.stack(r) for r in sc.reference.scalars(t + Tc)])

    R, st, inp, out = c_structs(gen["state_size"], False)
    lib.ara_init(ctypes.byref(st))
    x = np.asarray(jnp.concatenate([sc.q0, sc.dq0]).astype(dtype))
    ref = np.asarray(jnp.stack([jnp.stack(r) for r in sc.reference.scalars(jnp.zeros((), dtype))]))
    qs, qds, taus = [], [], []
    for k in range(n):
        for f, a in zip(FIELDS, (x[:2], x[2:], ref[0], ref[1], ref[2])):
            getattr(inp, f)[:] = [float(a[0]), float(a[1])]
        lib.ara_step(ctypes.byref(st), ctypes.byref(inp), R(Tc), ctypes.byref(out))
        qs.append(x[:2])
        qds.append(ref[0])
        taus.append(out.tau[:])
        x, ref = (
            np.asarray(v)
            for v in plant_and_ref(x, jnp.asarray(k), np.asarray(out.tau[:], np.float32))
        )
    settle = int(2.0 / Tc)
    m_c = loop_metrics(np.asarray(qs), np.asarray(qds), np.asarray(taus), settle)
    m_j = loop_metrics(q_j, qd_j, tau_j, settle)
    print("C loop", m_c, "JAX loop", m_j, "worst relative", np.max(np.abs(m_c / m_j - 1)))
    np.testing.assert_allclose(m_c, m_j, rtol=1e-3)
    assert m_j[0] > 1e-4  # a closed loop with an error to compare, not a rest
