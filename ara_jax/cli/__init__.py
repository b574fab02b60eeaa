"""The ``ara-jax`` command line."""

from .main import main as main
