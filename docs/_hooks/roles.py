"""A MkDocs hook: the docstrings' cross-references (``:func:`~ara_jax.sim.simulate```) as links.

The package's docstrings name other objects the way Sphinx does, ``:func:`name```,
``:class:`~a.b.C``` (``~``: show the last part), ``:meth:`.Local.name``` (a leading dot:
relative). Markdown renders
them as the role's text beside the code. Each page's HTML has the role dropped and the code
marked (:func:`on_page_content`); once every page is written, each mark whose name ends one
anchor of the API reference (``id="ara_jax.sim.simulate"``: mkdocstrings' headings), and only
one, becomes a link to it (:func:`on_post_build`); the others stay code.
"""

from __future__ import annotations

import html as _html
import os
import re
from pathlib import Path

ROLES = "func|class|meth|data|mod|attr|obj|exc|const"
ROLE = re.compile(rf":(?:py:)?(?:{ROLES}):<code>(~?)([^<]*)</code>")
MARK = re.compile(r'<code class="ara-ref" data-ref="([^"]*)">([^<]*)</code>')
ANCHOR = re.compile(r'id="(ara_jax[\w.]*)"')


def _mark(m: re.Match) -> str:
    tilde, name = m.group(1), _html.unescape(m.group(2)).strip()
    shown = name.rsplit(".", 1)[-1] if tilde else name.lstrip(".")
    ref = name.lstrip("~.")
    return f'<code class="ara-ref" data-ref="{_html.escape(ref)}">{_html.escape(shown)}</code>'


def on_page_content(html: str, page, config, files) -> str:
    return ROLE.sub(_mark, html)


def resolve(ref: str, anchors: dict[str, str]) -> str | None:
    """The anchor a reference names: itself, or the one anchor it is the dotted end of."""
    if ref in anchors:
        return ref
    hits = [a for a in anchors if a.endswith("." + ref)]
    return hits[0] if len(hits) == 1 else None


def on_post_build(config) -> None:
    site = Path(config["site_dir"])
    pages = sorted(site.rglob("*.html"))
    anchors: dict[str, Path] = {}
    for page in (site / "api").glob("*.html"):
        for a in ANCHOR.findall(page.read_text(encoding="utf-8")):
            anchors.setdefault(a, page)
    for page in pages:
        text = page.read_text(encoding="utf-8")
        if "ara-ref" not in text:
            continue

        def link(m: re.Match, page=page) -> str:
            target = resolve(_html.unescape(m.group(1)), anchors)
            code = f"<code>{m.group(2)}</code>"
            if target is None:
                return code
            rel = os.path.relpath(anchors[target], page.parent).replace(os.sep, "/")
            return f'<a href="{rel}#{target}">{code}</a>'

        page.write_text(MARK.sub(link, text), encoding="utf-8")
