"""The package's layering (docs/architecture.md): no import cycle, and imports point down the
layers, but for the ones listed here, which the typed parameter tree is to remove."""

import importlib.util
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
