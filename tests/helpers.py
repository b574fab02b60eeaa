"""Shared helpers: short-horizon scenarios built from config dicts."""

import os

import jax
import jax.numpy as jnp

from ara_jax.config import build_scenario, resolve, sim_settings
from ara_jax.sim import simulate

SIM = jax.jit(simulate, static_argnums=(1, 2))

#: Three RBF nodes per input instead of the paper's seven, for the gradient checks: a property
#: of the derivative holds at any node count, and the reverse-mode program of three nodes
#: compiles in half the time (4.0 s against 8.7 s, traced in 3.3 s against 6.1 s: the adaptive
#: loop's gradient, one core of the 2-core AMD EPYC, 2026-12-17).
THREE_NODES = {"controller.rbf.centres": [-1.2, 0.0, 1.2]}


def command_environment(**extra) -> dict:
    """This process's environment without the suite's XLA options and compile level
    (tests/conftest.py): a process started with it runs as the command runs for a user."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_DISABLE_MOST_OPTIMIZATIONS"}
    return {**env, "XLA_FLAGS": "", **extra}


def nested(flat: dict) -> dict:
    """{"a.b": 1} -> {"a": {"b": 1}}."""
    out: dict = {}
    for k, v in flat.items():
        node = out
        parts = k.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return out


def make(flat: dict | None = None, dtype=jnp.float64, short=True):
    """(cfg, scenario, settings); the precision follows ``dtype`` unless ``flat`` names one
    (float64, or the default compensated float32)."""
    base = {"sim.t_final": 0.4, "sim.save_dt": 0.02, "sim.settle_time": 0.2} if short else {}
    flat = dict(flat or {})
    if "sim.precision" not in flat:
        flat["sim.precision"] = "float64" if dtype == jnp.float64 else "compensated"
    cfg = resolve(nested({**base, **flat}))
    return cfg, build_scenario(cfg, dtype), sim_settings(cfg)


#: A small free-flying robot as TOML: the Table 2 arm (friction off, a PD controller) under the
#: default heavy body at [0, 0, 2] m, 0.2 s (tests/test_free_cli.py, test_free_sweep.py).
FREE_PD = """
[plant]
model = "physical"
mount = [0.0, 0.0, -0.15]
payload_mass = 0.5
[disturbance]
coulomb = [0.0, 0.0]
[controller]
kind = "pd"
[base]
motion = "free"
[flight]
position = [0.0, 0.0, 2.0]
[sim]
t_final = 0.2
save_dt = 0.05
settle_time = 0.1
"""


def assert_central_differences(
    loss, grad: dict, theta: dict, batch, h=1e-5, rtol=1e-4, atol=1e-12, nonzero=True
):
    """Every element of the gradient ``grad`` (a dict like ``theta``) of ``loss(theta, batch)``
    against its central difference with step ``h``, and (``nonzero``) each difference nonzero:
    the check would pass on a loss that ignored the parameter otherwise. A caller whose loss
    does ignore some elements (a gain of an axis the scenario never moves) checks the ones that
    matter itself."""
    import numpy as np

    for k in grad:
        for idx in np.ndindex(np.shape(theta[k])):
            tp = {**theta, k: theta[k].at[idx].add(h)}
            tm = {**theta, k: theta[k].at[idx].add(-h)}
            fd = (loss(tp, batch) - loss(tm, batch)) / (2 * h)
            np.testing.assert_allclose(grad[k][idx], fd, rtol=rtol, atol=atol)
            assert not nonzero or abs(float(fd)) > 0, (k, idx)


def scaled(v, f: float):
    """Every float of a JSON value times ``f`` (integers, strings and flags as they are): a
    tuned.json block with other values, for the round-trip tests."""
    if isinstance(v, list):
        return [scaled(x, f) for x in v]
    if isinstance(v, dict):
        return {k: scaled(x, f) for k, x in v.items()}
    return v * f if isinstance(v, float) else v
