"""Correctness tests run in float64 (jax_enable_x64); the float32 checks ask for it explicitly."""

import os

os.environ.setdefault("XLA_FLAGS", "")
os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
