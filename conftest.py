"""Doc tests: the ``python`` and ``bash`` blocks of the Markdown docs run as tests (``tests/doc_blocks.py``).

``pyproject.toml``'s ``testpaths`` name ``README.md``, ``CONTRIBUTING.md`` and ``docs``, so the plain
``python -m pytest`` collects them. Without Sybil (the ``dev`` extra) each page is one skipped test.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.doc_blocks import DOC_PATTERNS, ROOT, doc_sybil

# docs/_ext holds the site's mkdocs hooks, not importable test modules (--doctest-modules would import them)
collect_ignore = ["docs/_ext"]

try:
    _collect = doc_sybil().pytest()
except ImportError:  # e.g. the gymnasium 0.29 test env of .ci/run, which runs no doc test
    _collect = None


class _NoSybil(pytest.File):
    def collect(self):
        yield _NoSybilItem.from_parent(self, name="sybil")


class _NoSybilItem(pytest.Item):
    def runtest(self) -> None:
        pytest.skip("the doc tests need sybil: pip install -e '.[dev]'")


def pytest_collect_file(file_path: Path, parent: pytest.Collector):
    if file_path.suffix != ".md":
        return None
    if _collect is not None:
        return _collect(file_path, parent)
    try:
        rel = file_path.resolve().relative_to(ROOT)
    except ValueError:
        return None
    if any(rel.match(pattern) for pattern in DOC_PATTERNS):
        return _NoSybil.from_parent(parent, path=file_path)
    return None
