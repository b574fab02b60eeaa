"""Errors that name the offending field, so the CLI can print one line and exit 2."""

from __future__ import annotations


class AraError(Exception):
    """Base class of every error ara-jax raises on bad input."""


class ParameterError(AraError, ValueError):
    """A model or controller parameter is out of range.

    The message always starts with the field's name, then what was expected.
    """

    def __init__(self, field: str, expected: str, got: object = None):
        self.field = field
        self.expected = expected
        self.got = got
        msg = f"{field}: expected {expected}"
        if got is not None:
            msg += f", got {got!r}"
        super().__init__(msg)


class ConfigError(AraError, ValueError):
    """One or more problems in a configuration; each names its key."""

    def __init__(self, problems: list[str] | str):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


class Problems:
    """Every problem of several checks, each once: ``problems(fn, *args)`` runs ``fn`` and keeps
    what a ConfigError from it names (returning None then, else what ``fn`` returns);
    :meth:`raise_any` raises them together."""

    def __init__(self):
        self.problems: list[str] = []

    def __call__(self, fn, *args):
        try:
            return fn(*args)
        except ConfigError as e:
            self.problems.extend(p for p in e.problems if p not in self.problems)
            return None

    def raise_any(self) -> None:
        if self.problems:
            raise ConfigError(self.problems)


class AraNotice(UserWarning):
    """Input changed or left unused what the config said (gains switching the controller kind,
    a table the chosen controller does not read). Issued with :func:`warnings.warn`; the CLI
    prints each as one ``ara-jax: notice:`` line on stderr."""
