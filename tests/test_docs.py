"""The documentation site: it builds with ``--strict`` (a broken link, a missing reference or a
page outside the navigation fails), its API pages document every public name, and its search
finds them; the README stays a front door."""

from __future__ import annotations

import importlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytest.importorskip("mkdocs")
pytest.importorskip("mkdocstrings_handlers.python")

#: Modules whose ``__all__`` the API reference documents: the face, the subpackages, and the
#: batch and tune layers' modules (their packages import nothing themselves).
MODULES = (
    "ara_jax",
    "ara_jax.app",
    "ara_jax.config",
    "ara_jax.control",
    "ara_jax.io",
    "ara_jax.model",
    "ara_jax.sim",
    "ara_jax.batch.run",
    "ara_jax.batch.envelope",
    "ara_jax.tune.params",
    "ara_jax.tune.problem",
    "ara_jax.tune.gradients",
    "ara_jax.tune.pieces",
    "ara_jax.tune.methods",
    "ara_jax.tune.loop",
    "ara_jax.tune.tune",
    "ara_jax.tune.identify",
    "ara_jax.io.logs",
)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    res = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"),
         "--site-dir", str(out)],
        cwd=ROOT, capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-4000:]
    return out


def _anchors(site: Path) -> set[str]:
    ids = set()
    for page in (site / "api").glob("*.html"):
        ids |= set(re.findall(r'id="(ara_jax[\w.]*)"', page.read_text()))
    return ids


def _paths(module: str, name: str, value) -> set[str]:
    """The identifiers under which the reference may document ``module.name``: as exported, or
    where it is defined."""
    import ara_jax

    paths = {f"{module}.{name}"}
    paths |= {f"ara_jax.{n}" for n in ara_jax.__all__ if getattr(ara_jax, n) is value}  # face
    if hasattr(value, "__module__") and hasattr(value, "__qualname__"):
        paths.add(f"{value.__module__}.{value.__qualname__}")
    if getattr(value, "__name__", "").startswith("ara_jax."):  # a module
        paths.add(value.__name__)
    for other in MODULES:  # a constant a face re-exports: where its own module documents it
        mod = importlib.import_module(other)
        if name in getattr(mod, "__all__", ()) and getattr(mod, name) is value:
            paths.add(f"{other}.{name}")
    return paths


def test_every_public_name_has_its_api_entry(site):
    anchors = _anchors(site)
    missing = []
    for module in MODULES:
        mod = importlib.import_module(module)
        for name in mod.__all__:
            if name == "__version__":
                continue
            if not _paths(module, name, getattr(mod, name)) & anchors:
                missing.append(f"{module}.{name}")
    assert missing == [], missing


def test_the_api_check_can_fail(site):
    """A name that no page documents is found missing."""
    anchors = _anchors(site)
    assert "ara_jax.simulate_batch" in anchors
    assert not _paths("ara_jax", "no_such_name", None) & anchors


def test_the_search_finds_simulate_batch_on_its_api_page(site):
    index = json.loads((site / "search" / "search_index.json").read_text())
    hits = [d["location"] for d in index["docs"] if "simulate_batch" in d["title"]]
    assert any(h.startswith("api/") and "simulate_batch" in h for h in hits), hits
    # Its entry carries the docstring's text, which the search matches words against.
    where = "api/index.html#ara_jax.simulate_batch"
    entry = next(d for d in index["docs"] if d["location"] == where)
    assert "batch" in entry["text"].lower() and len(entry["text"]) > 80


def test_every_docs_page_is_in_the_navigation(site):
    docs = ROOT / "docs"
    pages = {p.relative_to(docs).with_suffix(".html") for p in docs.rglob("*.md")}
    built = {p.relative_to(site) for p in site.rglob("*.html")}
    assert pages <= built
    nav = (site / "index.html").read_text()
    for page in sorted(pages):
        assert f'href="{page.as_posix()}"' in nav or page.as_posix() == "index.html", page


def test_the_readme_is_a_front_door():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    # The tour's section markers, which the site's home page includes.
    assert text.count("--8<-- [start:tour]") == 1 and text.count("--8<-- [end:tour]") == 1


def test_docstring_cross_references_are_links_not_roles(site):
    """The docstrings' Sphinx roles (``:func:`~ara_jax.sim.simulate```) are gone from the API
    pages; a reference to a documented name is a link to its anchor (docs/_hooks/roles.py)."""
    text = (site / "api" / "batch_tune.html").read_text()
    assert not re.search(r":(func|class|meth|data|mod|attr):<code>", text)
    links = re.findall(r'<a href="([\w.]*)#(ara_jax[\w.]*)"><code>', text)
    assert len(links) > 10
    for page, anchor in links:  # each points at an anchor that exists on its page
        assert f'id="{anchor}"' in (site / "api" / page).read_text(), (page, anchor)
