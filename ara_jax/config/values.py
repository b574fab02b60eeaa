"""The value checks of the config's keys: one parser per kind of :class:`~ara_jax._declare.Spec`
(``Spec.kind``), each returning the value normalised (a float, a tuple, a float64 array) or None
after adding one problem line that names the key and says what was expected
(``Spec.expected``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._declare import Spec

__all__ = ["check_value", "is_number", "shown", "VALUE_PARSERS"]


def is_number(x) -> bool:
    """An int or a float, not a bool."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def shown(v) -> str:
    """A value as an error message shows it: a long list by its length (a learned basis's
    weights run to thousands), anything else as its repr."""
    return f"a list of {len(v)} values" if isinstance(v, list) and len(v) > 8 else repr(v)


def _bad(key: str, f: Spec, v: Any, problems: list[str], extra: str = "") -> None:
    """Add the line for a value ``v`` of ``key`` that ``f`` refuses: what was expected, and
    what came."""
    problems.append(f"{key}: expected {f.expected()}, got {shown(v)}{extra}")


def check_value(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """Check one value by its kind's parser (:data:`VALUE_PARSERS`); return its normalised form
    (or None after recording a problem)."""
    return VALUE_PARSERS[f.kind](key, f, v, problems)


def _str(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """One of the key's choices."""
    if not isinstance(v, str) or v not in (f.choices or ()):
        return _bad(key, f, v, problems)
    return v


def _bool(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """true or false."""
    return v if isinstance(v, bool) else _bad(key, f, v, problems)


def _int(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """An integer in range."""
    in_range = f.in_range
    if isinstance(v, bool) or not isinstance(v, int) or not in_range(v):
        return _bad(key, f, v, problems)
    return v


def _float(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """A number in range."""
    in_range = f.in_range
    if not is_number(v) or not in_range(float(v)):
        return _bad(key, f, v, problems)
    return float(v)


def _ints(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """A non-empty list of integers in range."""
    in_range = f.in_range
    ok = isinstance(v, list) and v and all(isinstance(x, int) and not isinstance(x, bool)
                                           for x in v)  # fmt: skip
    if not ok or not all(in_range(x) for x in v):
        return _bad(key, f, v, problems)
    return tuple(v)


def _weights(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """A non-empty list (or 1-D array) of finite numbers: a learned basis's weights."""
    if isinstance(v, np.ndarray) and v.ndim == 1 and v.size:
        a = np.asarray(v, np.float64)
    elif isinstance(v, list) and v and all(is_number(x) for x in v):
        a = np.asarray(v, np.float64)
    else:
        return _bad(key, f, v, problems)
    return a if np.all(np.isfinite(a)) else _bad(key, f, v, problems)


def _vec(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """``n`` numbers in range (one number: every element)."""
    in_range = f.in_range
    if is_number(v):  # one number for every element
        v = [v] * (f.n or 1)
    if not isinstance(v, list) or len(v) != f.n or not all(is_number(x) for x in v):
        return _bad(key, f, v, problems)
    if not all(in_range(float(x)) for x in v):
        return _bad(key, f, v, problems)
    return np.asarray(v, dtype=np.float64)


def _scalar_or_vec(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """A number, or a list of numbers, in range (a per-rotor key too)."""
    in_range = f.in_range
    if is_number(v):
        return float(v) if in_range(float(v)) else _bad(key, f, v, problems)
    if isinstance(v, list) and v and all(is_number(x) for x in v):
        if all(in_range(float(x)) for x in v):
            return np.asarray(v, dtype=np.float64)
    return _bad(key, f, v, problems)


def _centres(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """A list of numbers or a matrix's rows, finite: RBF centres."""
    if isinstance(v, list) and v and all(is_number(x) for x in v):
        a = np.asarray(v, dtype=np.float64)
    elif (
        isinstance(v, list)
        and v
        and all(isinstance(r, list) and r and all(is_number(x) for x in r) for r in v)
        and len({len(r) for r in v}) == 1
    ):
        a = np.asarray(v, dtype=np.float64)
    else:
        return _bad(key, f, v, problems)
    if not np.all(np.isfinite(a)):
        return _bad(key, f, v, problems)
    return a


def _inertia(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """Principal values (a diagonal) or the whole symmetric matrix."""
    in_range = f.in_range
    if isinstance(v, list) and len(v) == 3 and all(is_number(x) for x in v):
        if not all(in_range(float(x)) for x in v):
            return _bad(key, f, v, problems)
        return np.asarray(v, dtype=np.float64)  # the model reads (3,) as the diagonal
    rows = isinstance(v, list) and len(v) == 3
    if rows and all(isinstance(r, list) and len(r) == 3 for r in v):
        if all(is_number(x) and math.isfinite(x) for r in v for x in r):
            return np.asarray(v, dtype=np.float64)
    return _bad(key, f, v, problems)


def _points(key: str, f: Spec, v: Any, problems: list[str]) -> Any:
    """A list of [x, y, z] points, finite: the first bad one named by its number."""
    if not isinstance(v, list) or not v:
        return _bad(key, f, v, problems)
    for i, r in enumerate(v):  # the first bad point by its number, not the whole list
        ok = isinstance(r, list) and len(r) == 3
        if not ok or not all(is_number(x) and math.isfinite(x) for x in r):
            problems.append(f"{key}: point {i + 1} of {len(v)} is {shown(r)}; expected "
                            "[x, y, z] of finite numbers, one point per rotor")  # fmt: skip
            return None
    return np.asarray(v, dtype=np.float64)


#: The parser of each ``Spec.kind``.
VALUE_PARSERS = {
    "str": _str,
    "bool": _bool,
    "int": _int,
    "float": _float,
    "ints": _ints,
    "weights": _weights,
    "vec": _vec,
    "scalar_or_vec": _scalar_or_vec,
    "per_rotor": _scalar_or_vec,
    "centres": _centres,
    "inertia": _inertia,
    "points": _points,
}
