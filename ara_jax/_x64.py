"""JAX's 64-bit types, turned on where a float64 run starts, never at import.

Importing ara_jax changes no process-wide setting. A run at ``sim.precision = "float64"`` needs
JAX's 64-bit mode: :func:`ensure_x64` turns it on, once, where such a run picks its dtype
(``sim.simulate.precision_dtype``), and the ``ara-jax`` command turns it on at its start. The
float32 programs (``"float32"``, ``"compensated"``) build every array in float32 explicitly and
give the same results, bit for bit, with the mode on or off (measured on case 7.2, adaptive and
robust with an actuator and a sensor: identical metrics and trajectories).
"""

from __future__ import annotations

import jax

__all__ = ["ensure_x64"]


def ensure_x64() -> None:
    """Turn JAX's 64-bit mode on for the process, if it is off (what a float64 run needs)."""
    if not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
