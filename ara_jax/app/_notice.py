"""How the command shows a notice (:class:`~ara_jax._errors.AraNotice`): one line on stderr,
``ara-jax: notice: ...``; any other warning as Python shows it. The command's process and each
process the demo starts (app/demo.py) install it while they run."""

from __future__ import annotations

import sys
import warnings

from .._errors import AraNotice

__all__ = ["show_notice"]

_default_showwarning = warnings.showwarning


def show_notice(message, category, filename, lineno, file=None, line=None):
    """A ``warnings.showwarning``: a notice as the command's one line, anything else as Python's
    own would show it."""
    if issubclass(category, AraNotice):
        print(f"ara-jax: notice: {message}", file=sys.stderr, flush=True)
    else:
        _default_showwarning(message, category, filename, lineno, file, line)
