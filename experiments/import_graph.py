"""The import graph of ara_jax, by layer (docs/architecture.md).

    python experiments/import_graph.py            # every import between packages, by layer
    python experiments/import_graph.py --dot      # Graphviz: ... --dot | dot -Tpng > deps.png

Reads the source with ``ast`` (imports at module level and inside functions alike, so a
function-local import cannot hide a cycle) and reports the module cycles and the imports that
point up the layers. tests/test_architecture.py holds the same checks.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "ara_jax"

#: The layers, bottom first: a package may import its own layer and those below it.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("base", ("_errors", "_version", "_materialize", "_declare", "_x64", "io")),
    ("model", ("model",)),
    ("control", ("control",)),
    ("sim", ("sim",)),
    ("batch and tune", ("batch", "tune")),
    ("config", ("config",)),
    ("app", ("app", "__main__", "__init__")),
]
#: Modules that sit in another layer than their folder's (none: the folders are the layers).
MODULE_LAYER: dict[str, str] = {}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports() -> dict[str, set[str]]:
    """``module -> the ara_jax modules it imports`` (a package import counts as its
    ``__init__``; ``from pkg import mod`` as ``pkg.mod`` when that is a module)."""
    modules = {module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in modules.items():
        pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
        out: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                subs = [f"{target}.{a.name}" for a in node.names]
                # `from pkg import mod` imports the module; the package only for its names.
                targets = subs if all(x in modules for x in subs) else [target, *subs]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            for t in targets:
                if t in modules and t != mod:
                    out.add(t)
        graph[mod] = out
    return graph


def layer_of(mod: str) -> int:
    if mod in MODULE_LAYER:
        return [name for name, _ in LAYERS].index(MODULE_LAYER[mod])
    parts = mod.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    for i, (_, packages) in enumerate(LAYERS):
        if top in packages:
            return i
    raise KeyError(f"{mod}: in no layer of LAYERS")


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected set of more than one module (Tarjan), each a cycle or more."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def upward(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Imports from a lower layer into a higher one (the package face excluded: it imports
    everything to re-export it, and nothing below imports it)."""
    return sorted(
        (m, t)
        for m, ts in graph.items()
        for t in ts
        if m != "ara_jax" and layer_of(t) > layer_of(m)
    )


def _package(mod: str) -> str:
    """A module's package below ara_jax (``ara_jax.sim.params`` -> ``sim``; a top-level module
    is its own)."""
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def public_names(path: Path) -> set[str] | None:
    """The names a module's ``__all__`` lists (a literal list or tuple, ``+=`` included), or
    None where it has none."""
    names: set[str] | None = None
    for node in ast.parse(path.read_text()).body:
        target, value = None, None
        if isinstance(node, ast.Assign) and len(node.targets) == 1:
            target, value = node.targets[0], node.value
        elif isinstance(node, ast.AugAssign):
            target, value = node.target, node.value
        if isinstance(target, ast.Name) and target.id == "__all__":
            if isinstance(value, (ast.List, ast.Tuple)):
                names = (names or set()) | {
                    e.value for e in value.elts if isinstance(e, ast.Constant)
                }
    return names


def private_imports() -> list[tuple[str, str, str]]:
    """``(importer, module, name)`` for each ``from module import name`` across packages of a
    name that is not in that module's ``__all__`` (a submodule, and a module that is private and
    so named, ``_errors``, are fine). The package faces (``__init__``) re-export: they count as
    their names' home."""
    modules = {module_name(p): p for p in ROOT.rglob("*.py")}
    out = []
    for mod, path in modules.items():
        pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom):
                continue
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target not in modules or _package(target) == _package(mod):
                continue
            if target.rsplit(".", 1)[-1].startswith("_") or mod == "ara_jax":
                continue
            public = public_names(modules[target])
            for a in node.names:
                if f"{target}.{a.name}" in modules:
                    continue
                if public is None or a.name not in public:
                    out.append((mod, target, a.name))
    return sorted(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dot", action="store_true", help="print Graphviz dot of package imports")
    args = ap.parse_args(argv)
    graph = imports()
    names = [n for n, _ in LAYERS]
    if args.dot:
        print("digraph ara_jax {\n  rankdir=BT; node [shape=box];")
        edges = set()
        for m, ts in graph.items():
            for t in ts:
                a, b = ".".join(m.split(".")[:2]), ".".join(t.split(".")[:2])
                if a != b:
                    edges.add((a, b))
        for a, b in sorted(edges):
            print(f'  "{a}" -> "{b}";')
        print("}")
        return 0
    for i, (name, packages) in enumerate(LAYERS):
        print(f"{i} {name}: {', '.join(packages)}")
    cyc = cycles(graph)
    print(f"\nimport cycles: {len(cyc)}")
    for c in cyc:
        print("  " + " <-> ".join(c))
    up = upward(graph)
    print(f"\nimports up the layers: {len(up)}")
    for m, t in up:
        print(f"  {m} ({names[layer_of(m)]}) -> {t} ({names[layer_of(t)]})")
    return 1 if cyc else 0


if __name__ == "__main__":
    sys.exit(main())
