"""docs/config.md, made from the schema: every key with its type, default, unit and what it
accepts (``python experiments/config_reference.py`` writes it; tests/test_files.py compares the
file with it)."""

from __future__ import annotations

import json

from .._declare import MISSING, Derived, Spec, subtables
from ..control.kinds import CONTROLLER_KINDS
from .schema import KIND_COMMON, KIND_TABLES, OPTIONAL_TABLES, SCHEMA, key_unit, kind_specs

__all__ = ["reference_markdown"]


def _default_text(key: str, f: Spec | None = None) -> str:
    """What an omitted key means, in words (docs/config.md)."""
    f = SCHEMA.get(key) if f is None else f
    table = key.split(".", 1)[0]
    if key.startswith("controller.model."):
        return "model_scale x the true plant without its payload"
    if f is None:
        return ""
    if f.default_text:
        return f.default_text
    if isinstance(f.default, Derived):
        return f.default.words
    if f.default is MISSING:
        return ""
    text = json.dumps(f.default) if not isinstance(f.default, str) else repr(f.default)
    return f"{text} (with a [{table}] table)" if table in OPTIONAL_TABLES else text


def reference_markdown() -> str:
    """docs/config.md: every config key with its type, default, unit and what it accepts (made
    from SCHEMA and DEFAULT_CONFIG, so it cannot drift; a test compares the file with it)."""
    lines = [
        "# Configuration keys",
        "",
        "Every key of a scenario's TOML, its default when omitted (the paper's case 7.2), its",
        "unit and what it accepts. Generated from `ara_jax/config/schema.py` by",
        "`python experiments/config_reference.py`; `[sweep]` and `[tune]` are in the docstrings",
        "of `ara_jax/config/sweep.py` and `ara_jax/config/tune.py`.",
        "",
        "| key | default | unit | accepts | sweepable |",
        "|---|---|---|---|---|",
    ]
    for key, f, kinds in _reference_rows():
        accepts = f.expected().replace("|", "\\|")
        if f.doc:
            accepts += f"; {f.doc}"
        if kinds is not None:
            accepts += f"; {kinds[0]} = " + ", ".join(repr(k) for k in kinds[1])
        default = _default_text(key, f).replace("|", "\\|")
        row = [f"`{key}`", default, f.unit or key_unit(key), accepts]
        row.append("yes" if f.numeric else "no (structural)")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def _reference_rows():
    """``(key, spec, kinds)`` for docs/config.md: every key once, but a kind table's key once
    per distinct declaration, with the kinds that read it (None: not a kind's own key)."""
    for key, f in SCHEMA.items():
        table, _, name = key.partition(".")
        reg = KIND_TABLES.get(table)
        if reg is not None and "." not in name and name not in KIND_COMMON[table]:
            groups: list[tuple[Spec, list[str]]] = []  # specs hold lists: grouped by equality
            for kind in reg:
                own = kind_specs(kind, table).get(key)
                if own is None:
                    continue
                same = next((g for g in groups if g[0] == own), None)
                if same is None:
                    groups.append((own, [kind]))
                else:
                    same[1].append(kind)
            yield from ((key, own, (f"{table}.{reg.key}", kinds)) for own, kinds in groups)
        elif key.startswith(("controller.rbf.", "controller.model.", "controller.mlp.")):
            sub = key.split(".")[1]
            kinds = [k for k, cls in CONTROLLER_KINDS.items() if sub in subtables(cls)]
            yield key, f, ("controller.kind", kinds)
        else:
            yield key, f, None
