"""``python -m ara_jax`` is the ``ara-jax`` command."""

import sys

from .cli.main import entry

sys.exit(entry())
