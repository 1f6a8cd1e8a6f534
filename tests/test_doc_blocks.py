"""The doc-test machinery (``tests/doc_blocks.py``): what runs, in which namespace, and what is refused."""

from __future__ import annotations

import re
from pathlib import Path
from unittest import SkipTest

import pytest

from tests.doc_blocks import DOC_PATTERNS, ROOT, doc_sybil

#: Fence languages of the docs: ``python`` and ``bash`` run; ``text`` is for diagrams and output.
LANGUAGES = {"python", "bash", "text"}
FENCE = re.compile(r"^ *(```+|~~~+) *([^\s`]*)", re.MULTILINE)


def doc_files() -> list[Path]:
    return sorted({p for pattern in DOC_PATTERNS for p in ROOT.glob(pattern)})


def test_every_fenced_block_has_a_known_language():
    """An unlabelled or ``sh``/``console`` block would escape the doc tests: every fence is labelled."""
    assert len(doc_files()) >= 20
    bad = []
    for path in doc_files():
        opening = True
        for match in FENCE.finditer(path.read_text(encoding="utf-8")):
            if opening and match.group(2) not in LANGUAGES:
                line = path.read_text(encoding="utf-8")[: match.start()].count("\n") + 1
                bad.append(f"{path.relative_to(ROOT)}:{line}: {match.group(2)!r}")
            opening = not opening
    assert bad == [], f"label these blocks python, bash or text: {bad}"


def run_page(tmp_path: Path, text: str) -> list[BaseException | None]:
    """Evaluate every example of a Markdown page as the doc tests do; one outcome per example."""
    page = tmp_path / "page.md"
    page.write_text(text, encoding="utf-8")
    sybil = doc_sybil()
    document = sybil.parse(page)
    sybil.setup(document.namespace)
    outcomes: list[BaseException | None] = []
    try:
        for example in document.examples():
            try:
                example.evaluate()
                outcomes.append(None)
            except (Exception, SkipTest) as exc:
                outcomes.append(exc)
    finally:
        sybil.teardown(document.namespace)
    return outcomes


def test_python_blocks_run_standalone_unless_continued(tmp_path):
    page = "```python\nx = 1\n```\n\n```python\nprint(x)\n```\n\n<!-- continue -->\n```python\nx\n```\n"
    first, alone, directive, continued = run_page(tmp_path, page)
    assert first is None and directive is None
    assert isinstance(alone, NameError)  # the second block does not see the first one's names
    assert isinstance(continued, NameError)  # continue chains to the *previous* block, which failed
    page = "```python\nx = 1\n```\n\n<!-- continue -->\n```python\nassert x == 1\n```\n"
    assert run_page(tmp_path, page) == [None, None, None]


def test_bash_blocks_fail_on_any_failing_command_and_run_in_a_scratch_dir(tmp_path):
    ok = "```bash\n# a comment\ntest -e .venv/bin/python\npython -c 'import scripts, shields'\ntouch out.txt\n```\n"
    assert run_page(tmp_path, ok) == [None]
    assert not (ROOT / "out.txt").exists() and not (tmp_path / "out.txt").exists()
    (failed,) = run_page(tmp_path, "```bash\nfalse\necho not reached\n```\n")
    assert isinstance(failed, AssertionError) and "exited 1" in str(failed)
    (piped,) = run_page(tmp_path, "```bash\nfalse | cat\n```\n")
    assert isinstance(piped, AssertionError)  # pipefail


def test_skip_directive_skips_the_next_block_only_with_its_reason(tmp_path):
    page = '<!-- skip: next "needs a display" -->\n```bash\nfalse\n```\n\n```bash\ntrue\n```\n'
    directive, skipped, ran = run_page(tmp_path, page)
    assert directive is None and ran is None
    assert isinstance(skipped, SkipTest) and str(skipped) == "needs a display"


@pytest.mark.parametrize("name", ["README.md", "docs/howto/own_env.md", "docs/howto/ray.md"])
def test_the_docs_are_collected(pytestconfig, name):
    """``testpaths`` reaches the pages (the README's plain ``python -m pytest`` runs them)."""
    paths = pytestconfig.getini("testpaths")
    assert any(name == p or name.startswith(p.rstrip("/") + "/") for p in paths)
    assert doc_sybil().should_parse(ROOT / name)
