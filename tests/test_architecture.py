"""The package's architecture (docs/architecture.md): no import cycle, imports point down the
layers and take public names, a kind's name lives in its own module, and importing the package
changes no process-wide setting."""

import ast
import importlib.util
import os
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "import_graph", Path(__file__).resolve().parents[1] / "experiments" / "import_graph.py"
)
graph_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(graph_mod)

#: Known imports up the layers: none since the typed parameter tree (issue 13). A new entry
#: here needs a reason.
KNOWN_UPWARD: set[tuple[str, str]] = set()


@pytest.mark.check
def test_no_import_cycle():
    graph = graph_mod.imports()
    assert "ara_jax.config.load" in graph["ara_jax.app.main"]  # the reader sees local imports
    assert graph_mod.cycles(graph) == []


@pytest.mark.check
def test_imports_point_down_the_layers():
    graph = graph_mod.imports()
    for mod in graph:
        graph_mod.layer_of(mod)  # every module is in a layer
    assert set(graph_mod.upward(graph)) <= KNOWN_UPWARD


@pytest.mark.check
def test_the_reader_finds_a_cycle_and_an_upward_import():
    """The checks can fail: a made-up graph with a cycle and a model module importing config."""
    g = {
        "ara_jax.model.a": {"ara_jax.config.b"},
        "ara_jax.config.b": {"ara_jax.model.a"},
    }
    assert graph_mod.cycles(g) == [["ara_jax.config.b", "ara_jax.model.a"]]
    assert graph_mod.upward(g) == [("ara_jax.model.a", "ara_jax.config.b")]


@pytest.mark.check
def test_cross_package_imports_take_public_names():
    """A name imported from another package is in its module's ``__all__`` (or the module is
    private and so named): the public surface is explicit."""
    assert graph_mod.private_imports() == []


@pytest.mark.check
def test_the_import_reader_finds_a_private_name(tmp_path, monkeypatch):
    """The check can fail: a module importing a name its source module does not export."""
    pkg = tmp_path / "ara_jax"
    (pkg / "model").mkdir(parents=True)
    (pkg / "sim").mkdir()
    for d in (pkg, pkg / "model", pkg / "sim"):
        (d / "__init__.py").write_text("")
    (pkg / "model" / "m.py").write_text('__all__ = ["a"]\na = 1\nb = 2\n')
    (pkg / "sim" / "s.py").write_text("from ..model.m import a, b\n")
    monkeypatch.setattr(graph_mod, "ROOT", pkg)
    assert graph_mod.private_imports() == [("ara_jax.sim.s", "ara_jax.model.m", "b")]


def _string_constants(path: Path):
    """``(line, value)`` of every string constant of a module but its docstrings."""
    tree = ast.parse(path.read_text())
    docs = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                docs.add(id(body[0].value))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            yield node.lineno, node.value


def _kind_literals(root: Path, kinds: dict[str, str]) -> list[tuple[str, int, str]]:
    """``(file, line, kind)`` for a kind's name spelled as a string outside its own module and
    the registries (``kinds``: name -> the files of its modules, relative to ``root``)."""
    allowed = {"control/kinds.py"}  # the controller registry (its default kind)
    allowed |= {"model/base.py"}  # the base kinds' module holds the registry and its default
    allowed |= {"control/flight.py"}  # the flight kinds' module holds theirs
    # The same word with another meaning: tune.centres = "free" (unordered RBF centres).
    other_meaning = {("config/tune_spec.py", "free")}
    out = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        for line, value in _string_constants(path):
            if (rel, value) in other_meaning:
                continue
            if value in kinds and rel not in kinds[value] and rel not in allowed:
                out.append((rel, line, value))
    return out


def _kind_files() -> dict[str, str]:
    """Each kind's name (controllers, bases, flight controllers) -> the files of its modules."""
    import inspect

    from ara_jax.config.schema import KIND_TABLES

    root = Path(graph_mod.ROOT)
    out: dict[str, set[str]] = {}  # a name may be a kind of two tables ("open_loop")
    for reg in KIND_TABLES.values():
        for name, cls in reg.items():
            out.setdefault(name, set()).add(
                Path(inspect.getsourcefile(cls)).relative_to(root).as_posix()
            )
    return out


@pytest.mark.check
def test_a_kind_name_is_spelled_in_its_own_module_only():
    """Adding a kind is its module and one registration line: no other module of the package
    spells a kind's name, a controller's or a base's (a new kind needs no if-branch
    elsewhere)."""
    kinds = _kind_files()
    assert {"pid", "robust", "fixed", "hover"} <= set(kinds)
    assert _kind_literals(Path(graph_mod.ROOT), kinds) == []


@pytest.mark.check
def test_the_kind_literal_check_can_fail(tmp_path):
    (tmp_path / "control").mkdir()
    (tmp_path / "control" / "robust.py").write_text('kind = "robust"\n')
    (tmp_path / "config.py").write_text(
        '"""robust: a docstring is fine."""\nif k == "robust": pass\n'
    )
    found = _kind_literals(tmp_path, {"robust": {"control/robust.py"}})
    assert found == [("config.py", 2, "robust")]


_SETTINGS_PROBE = r"""
import json, os, jax
names = sorted(n for n in jax.config.values if n.startswith(("jax_", "xla_")))
def snapshot():
    return {n: repr(jax.config.values[n]) for n in names}, os.environ.get("XLA_FLAGS")
before = snapshot()
import ara_jax, ara_jax.app.main, ara_jax.config.tune  # the package face and the command
after = snapshot()
changed = sorted(n for n in names if before[0][n] != after[0][n])
print(json.dumps({"changed": changed, "xla_flags": [before[1], after[1]]}))
"""


@pytest.mark.check
def test_importing_the_package_changes_no_process_setting():
    """``import ara_jax`` (and its command's module) leaves every JAX option and XLA_FLAGS as
    they were: a run that needs float64 asks for it where it starts."""
    import json
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("JAX_ENABLE_X64", "XLA_FLAGS")}
    res = subprocess.run(
        [sys.executable, "-c", _SETTINGS_PROBE], capture_output=True, text=True, env=env,
        timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["changed"] == []
    assert out["xla_flags"][0] == out["xla_flags"][1]


_X64_PROBE = r"""
import json, jax, ara_jax
from ara_jax.config.build import build_free_scenario
from ara_jax.config.free import hover_thrust
seen = [jax.config.jax_enable_x64]
cfg = ara_jax.load_config("experiments/configs/free_flight.toml")  # a float64 free-base config
need = float(hover_thrust(cfg).sum())  # its check, in float64
seen.append(jax.config.jax_enable_x64)
sc = build_free_scenario(cfg)  # float64 by default: where the float64 work starts
seen.append(jax.config.jax_enable_x64)
dtype = str(jax.tree_util.tree_leaves(sc)[0].dtype)
print(json.dumps({"x64": seen, "dtype": dtype, "need": need}))
"""


@pytest.mark.check
def test_64_bit_mode_turns_on_where_float64_work_starts_not_at_loading():
    """One rule for JAX's 64-bit mode: importing ara_jax and loading (checking) a config leave
    it off, the hover check still computes in float64 (scoped), and building a scenario in
    float64 turns it on, so its arrays are float64 and not silently float32."""
    import json
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("JAX_ENABLE_X64",)}
    root = Path(graph_mod.ROOT).parent
    res = subprocess.run(
        [sys.executable, "-c", _X64_PROBE], capture_output=True, text=True, env=env, cwd=root,
        timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["x64"] == [False, False, True]
    assert out["dtype"] == "float64"
    assert out["need"] == pytest.approx(19.0 * 9.81, rel=1e-12)  # 18 kg robot, 1 kg payload


@pytest.mark.check
def test_every_public_name_resolves_in_a_fresh_interpreter():
    """Each name of ``ara_jax.__all__`` is reachable as ``ara_jax.<name>`` first thing in a new
    process (the face's names are lazy: ``presets``, a module its subpackage does not import
    itself, once failed unless another import had loaded it first)."""
    import subprocess
    import sys

    probe = "import ara_jax as aj\nfor n in aj.__all__:\n    getattr(aj, n)\nprint('ok')\n"
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


def _word_lines(root: Path, word: str) -> list[tuple[str, int]]:
    """``(file, line)`` of every line of the package's modules that spells ``word`` as a word."""
    import re

    pattern = re.compile(rf"\b{word}\b")
    return [
        (path.relative_to(root).as_posix(), i)
        for path in sorted(root.rglob("*.py"))
        for i, line in enumerate(path.read_text().splitlines(), 1)
        if pattern.search(line)
    ]


@pytest.mark.check
def test_no_module_asks_whether_the_body_flies():
    """The base kinds declare their loop, tables and initial state; nothing in the package
    branches on a ``flies`` flag (the loop interface and the declarations answer instead), and
    the check finds one where it is written."""
    assert _word_lines(Path(graph_mod.ROOT), "flies") == []


@pytest.mark.check
def test_the_word_check_can_fail(tmp_path):
    (tmp_path / "a.py").write_text("x = 1\nif base.flies:\n    pass\n")
    assert _word_lines(tmp_path, "flies") == [("a.py", 2)]


#: The longest function the package allows: one that fits on a screen. The argument parser's
#: table (app/main.py::build_parser) is data, one entry a command, and is exempt.
MAX_FUNCTION_LINES = 100
MAX_MODULE_LINES = 600
EXEMPT_FUNCTIONS = {("app/main.py", "build_parser")}


def _sizes(root: Path):
    """``(modules over the limit, functions over the limit)``: ``(file, lines)`` and ``(file,
    function, lines)`` of the package's modules."""
    big_modules, big_functions = [], []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        text = path.read_text()
        n = len(text.splitlines())
        if n > MAX_MODULE_LINES:
            big_modules.append((rel, n))
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES and (rel, node.name) not in EXEMPT_FUNCTIONS:
                    big_functions.append((rel, node.name, lines))
    return big_modules, big_functions


@pytest.mark.check
def test_modules_and_functions_fit_their_limits():
    """No module of the package over 600 lines, no function over 100 (one idea a file, a
    function on a screen)."""
    assert _sizes(Path(graph_mod.ROOT)) == ([], [])


@pytest.mark.check
def test_the_size_check_can_fail(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    (tmp_path / "a.py").write_text(f"def long():\n{body}\n" + "\n" * MAX_MODULE_LINES)
    modules, functions = _sizes(tmp_path)
    assert modules == [("a.py", MAX_MODULE_LINES + MAX_FUNCTION_LINES + 1)]
    assert functions == [("a.py", "long", MAX_FUNCTION_LINES + 1)]


@pytest.mark.check
def test_the_code_and_docs_speak_of_themselves_not_of_issue_numbers():
    """No ``#NN`` or "issue NN" in the package's text or the documentation: the code and the
    docs say what things are, not in which order they were asked for."""
    import re

    pattern = re.compile(r"\bissue #?\d+|(?<![\w&/])#\d{2,}\b")
    repo = Path(graph_mod.ROOT).parent
    paths = [*Path(graph_mod.ROOT).rglob("*.py"), *(repo / "docs").glob("*.md"),
             repo / "README.md"]  # fmt: skip
    found = [
        (p.relative_to(repo).as_posix(), i)
        for p in paths
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert found == []
