"""Shared helpers: short-horizon scenarios built from config dicts."""

import jax
import jax.numpy as jnp

from ara_jax.config import build_scenario, resolve, sim_settings
from ara_jax.sim import simulate

SIM = jax.jit(simulate, static_argnums=(1, 2))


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
