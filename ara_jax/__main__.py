"""``python -m ara_jax`` is the ``ara-jax`` command."""

import sys

from .app.main import entry

sys.exit(entry())
