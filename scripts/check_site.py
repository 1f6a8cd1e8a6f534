"""Check a built docs site: every formula is a maths element, and nothing loads from another host.

Example (CI runs it after ``mkdocs build --strict --site-dir site``)::

    python -m scripts.check_site site

Two checks over every ``*.html`` page (and, for the second, every ``*.css`` file) under the site folder:

* **Maths.** pymdownx.arithmatex (generic mode) wraps each formula in an element of class ``arithmatex``
  (``\\(…\\)`` inline, ``\\[…\\]`` display), which MathJax typesets. A ``$$`` left in the page text, or a
  ``$`` right beside a maths element, is TeX that was not recognised: a display block written inside a
  paragraph (no blank line before its ``$$``) comes out as inline maths between literal ``$`` signs.
  Text inside ``<code>``, ``<pre>``, ``<script>`` and ``<style>`` is not page text and is skipped.
* **Offline.** No ``<script src>``, stylesheet or font ``<link href>`` (``rel`` ``stylesheet``,
  ``preload``, ``preconnect``, ``dns-prefetch``), and no CSS ``url(…)`` or ``@import`` points to an
  ``http(s)://`` or protocol-relative ``//`` address: offline such a page shows raw TeX and fallback
  fonts. Every local script and stylesheet a page loads exists in the site (MathJax's bundle included:
  a missing one would leave the TeX raw as surely as an unreachable CDN).

Prints one line per finding and exits 1 when there is any; prints nothing and exits 0 otherwise.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Iterable
from html.parser import HTMLParser
from pathlib import Path

_REMOTE = re.compile(r"^\s*(?:https?:)?//", re.IGNORECASE)
_CSS_URL = re.compile(r"""(?:url\(\s*['"]?|@import\s+['"])([^'")\s]+)""", re.IGNORECASE)
# rel values whose href the browser fetches while loading the page (icons and canonical links are not
# loaded as page resources, and "canonical"/"alternate" name the page itself)
_LOADED_RELS = {"stylesheet", "preload", "preconnect", "dns-prefetch", "modulepreload"}
_SKIPPED = {"code", "pre", "script", "style"}
_VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}
_MATH = "\x00"  # stands for one maths element in the page text


class _Page(HTMLParser):
    """Collects a page's text (maths elements replaced by ``_MATH``) and the URLs it loads."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.text: list[str] = []
        self.loads: list[str] = []
        self.inline_css: list[str] = []
        self._stack: list[str] = []  # open elements, for the skipped and maths depths
        self._math_depth = 0  # > 0 inside a maths element (counts its open descendants too)
        self._skip_depth = 0

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: (v or "") for k, v in attrs}
        if tag == "script" and a.get("src"):
            self.loads.append(a["src"])
        if tag == "link" and _LOADED_RELS & set(a.get("rel", "").lower().split()):
            self.loads.append(a.get("href", ""))
        if "style" in a:
            self.inline_css.append(a["style"])
        if tag in _VOID:
            return
        if self._math_depth:
            self._math_depth += 1
        elif "arithmatex" in a.get("class", "").split():
            self._math_depth = 1
            self.text.append(_MATH)
        if self._skip_depth or tag in _SKIPPED:
            self._skip_depth += 1
        self._stack.append(tag)

    def handle_endtag(self, tag: str) -> None:
        if tag in _VOID or tag not in self._stack:
            return
        while self._stack:  # close unclosed children too (tolerant of sloppy HTML)
            open_tag = self._stack.pop()
            if self._math_depth:
                self._math_depth -= 1
            if self._skip_depth:
                self._skip_depth -= 1
            if open_tag == tag:
                break

    def handle_data(self, data: str) -> None:
        if self._stack and self._stack[-1] == "style":
            self.inline_css.append(data)
        if not self._math_depth and not self._skip_depth:
            self.text.append(data)


def stray_dollars(text: str) -> list[str]:
    """Excerpts of ``text`` (maths elements as ``\\x00``) with ``$$`` or a ``$`` beside a maths element.

    One excerpt per place: a maths element between two ``$`` signs is one finding.
    """
    found = []
    for m in re.finditer(r"\$\x00\$|\$\$|\$\x00|\x00\$", text):
        lo, hi = max(0, m.start() - 30), min(len(text), m.end() + 30)
        found.append(text[lo:hi].replace(_MATH, "<math>").replace("\n", " "))
    return found


def remote_urls_in_css(css: str) -> list[str]:
    """The ``url(…)`` and ``@import`` targets in ``css`` that point to another host."""
    return [u for u in _CSS_URL.findall(css) if _REMOTE.match(u)]


def _missing_local(loads: list[str], page_file: Path, site: Path) -> list[str]:
    """The local URLs in ``loads`` (relative to ``page_file``, or ``/``-rooted at ``site``) with no file."""
    missing = []
    for u in loads:
        path = u.split("#", 1)[0].split("?", 1)[0]
        if not path or _REMOTE.match(u) or ":" in path.split("/", 1)[0]:  # remote, data:, blob:, ...
            continue
        target = site / path.lstrip("/") if path.startswith("/") else page_file.parent / path
        if not target.is_file():
            missing.append(u)
    return missing


def check_html(html: str, page_file: Path | None = None, site: Path | None = None) -> list[str]:
    """Findings for one page: stray ``$`` signs, remotely loaded scripts, styles and fonts, and (given
    the page's file and the site folder) local scripts and stylesheets that do not exist."""
    page = _Page()
    page.feed(html)
    page.close()
    findings = [f"literal $ outside maths: ...{e}..." for e in stray_dollars("".join(page.text))]
    findings += [f"loads from another host: {u}" for u in page.loads if _REMOTE.match(u)]
    if page_file is not None and site is not None:
        findings += [f"loads a file the site lacks: {u}" for u in _missing_local(page.loads, page_file, site)]
    for css in page.inline_css:
        findings += [f"inline CSS loads from another host: {u}" for u in remote_urls_in_css(css)]
    return findings


def check_site(site: Path) -> list[str]:
    """All findings under the built site folder ``site``, each prefixed with its file."""
    if not site.is_dir():
        raise ValueError(f"site={str(site)!r} is not a folder; give the folder mkdocs built into")
    findings: list[str] = []
    files: Iterable[Path] = sorted(site.rglob("*.html"))
    for f in files:
        html = f.read_text(encoding="utf-8")
        findings += [f"{f.relative_to(site)}: {x}" for x in check_html(html, f, site)]
    for f in sorted(site.rglob("*.css")):
        css = f.read_text(encoding="utf-8", errors="replace")
        findings += [f"{f.relative_to(site)}: loads from another host: {u}" for u in remote_urls_in_css(css)]
    if not any(True for _ in site.rglob("*.html")):
        findings.append(f"{site}: no HTML page found (was the site built?)")
    return findings


def main(argv: list[str] | None = None) -> int:
    """``python -m scripts.check_site SITE_DIR``: print the findings, return 1 if any."""
    parser = argparse.ArgumentParser(
        prog="python -m scripts.check_site",
        description="Check a built docs site: no literal $$ outside maths, nothing loaded from another host.",
    )
    parser.add_argument("site", type=Path, help="the folder mkdocs built into (e.g. site)")
    args = parser.parse_args(argv)
    findings = check_site(args.site)
    for line in findings:
        print(line)
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main())
