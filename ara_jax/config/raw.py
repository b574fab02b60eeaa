"""A config's raw form: reading TOML, ``--set key=value`` overrides, dotted keys."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from .._errors import ConfigError

__all__ = ["load_toml", "flatten", "parse_override", "belongs"]


def load_toml(path: str | Path, field: str = "config") -> dict:
    """Read a TOML file; a syntax error is a ConfigError naming the file (an unreadable one
    names ``field``, the option that gave it)."""
    from ..io.files import read_bytes

    path = Path(path)
    data = read_bytes(path, field)
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a text file ({e.reason})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``key=value`` (value in TOML syntax; a bare word is a string)."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected key=value")
    key, value = text.split("=", 1)
    key, value = key.strip(), value.strip()
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return key, parsed


def belongs(key: str, prefix: str) -> bool:
    """Whether ``key`` is ``prefix`` or a key of its table (``controller.mlp.seed`` of
    ``controller.mlp``)."""
    return key == prefix or key.startswith(prefix + ".")
