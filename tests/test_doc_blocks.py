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


# Commands quoted inline in the prose (`python -m scripts.… ARGS`, `safe-envs-… ARGS`): too long to run
# here (the fenced blocks run their quick forms), but each must parse as written and name registered ids.
INLINE_COMMAND = re.compile(
    r"`((?:[A-Z_]+=\S+ +)*(?:python -m scripts\.\w+|safe-envs-(?:evaluate|bench|fuzz))(?:\s[^`]*)?)`"
)
ENTRY_POINTS = {
    "safe-envs-evaluate": ("safe_envs.tools.cli", "evaluate_main"),
    "safe-envs-bench": ("safe_envs.tools.cli", "bench_main"),
    "safe-envs-fuzz": ("safe_envs.tools.fuzz", "fuzz_main"),
}


def inline_commands() -> list[tuple[str, str]]:
    """``(where, command)`` for every inline command outside fenced blocks; placeholders left out."""
    found = []
    for path in doc_files():
        text = re.sub(r"^ *```.*?^ *```", "", path.read_text(encoding="utf-8"), flags=re.S | re.M)
        for match in INLINE_COMMAND.finditer(text):
            command = " ".join(match.group(1).split())
            if re.search(r"[<\[]|--out$", command):  # `<policy>`, `[--env-kwargs …]`, "`… --out` writes"
                continue
            found.append((str(path.relative_to(ROOT)), command))
    return found


class _Parsed(Exception):
    def __init__(self, parsed):
        self.parsed = parsed


def test_inline_commands_are_found():
    commands = {command for _, command in inline_commands()}
    assert "python -m scripts.bench_ray --seeds 50 --num-cpus 2" in commands
    assert len(commands) >= 20


@pytest.mark.parametrize(("where", "command"), inline_commands(), ids=lambda v: v)
def test_inline_command_parses_as_written(monkeypatch, where, command):
    import argparse
    import importlib
    import shlex

    import gymnasium as gym

    import safe_envs  # noqa: F401  (registers the ids)

    words = shlex.split(command)
    while "=" in words[0]:  # OMP_NUM_THREADS=1 …
        words.pop(0)
    if words[0] == "python":
        module, func, argv = importlib.import_module(words[2]), "main", words[3:]
    else:
        name, func = ENTRY_POINTS[words[0]]
        module, argv = importlib.import_module(name), words[1:]
    inside = []
    real_parse_args = argparse.ArgumentParser.parse_args

    def parse_args(self, args=None, namespace=None):
        ns = real_parse_args(self, args, namespace)
        if not inside:  # a script with its own argparse parser
            raise _Parsed(vars(ns))
        return ns

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_args)
    if hasattr(module, "parse_config"):
        real_parse_config = module.parse_config

        def parse_config(*args, **kwargs):
            inside.append(True)
            raise _Parsed(vars(real_parse_config(*args, **kwargs)))

        monkeypatch.setattr(module, "parse_config", parse_config)
    with pytest.raises(_Parsed) as parsed:  # a bad option or value exits with status 2 instead
        getattr(module, func)(argv)
    values = []
    for value in parsed.value.parsed.values():
        values.extend(value if isinstance(value, (list, tuple)) else [value])
    ids = [v for v in values if isinstance(v, str) and v.startswith("safe_envs/")]
    assert [i for i in ids if i not in gym.registry] == [], f"{where}: unregistered ids in {command!r}"
