"""``safe_envs.evaluation`` is the evaluation library and ``safe_envs.tools`` sits on top of it: the
library imports none of the tools, and the tools' old import paths are the very same modules."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

MOVED = ["bench", "step_bench", "throughput", "fuzz", "cli"]
OLD_PATHS = {f"safe_envs.evaluation.{name}" for name in MOVED}
ROOT = Path(importlib.import_module("safe_envs.evaluation").__file__).parent


@pytest.mark.parametrize("name", MOVED)
def test_old_path_is_the_moved_module(name):
    old = importlib.import_module(f"safe_envs.evaluation.{name}")
    new = importlib.import_module(f"safe_envs.tools.{name}")
    assert old is new
    assert getattr(importlib.import_module("safe_envs.evaluation"), name) is new


def test_evaluation_imports_no_tool():
    """No import statement in the library's modules (every ``safe_envs/evaluation/*.py``, lazy imports
    inside functions included) names a tool or a tool's old path."""
    found = {}
    for path in sorted(ROOT.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module:
                targets = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
            elif isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                continue
            bad = [t for t in targets if t.startswith("safe_envs.tools") or t in OLD_PATHS]
            if bad:
                found.setdefault(path.name, []).extend(bad)
    assert found == {}


def test_the_old_paths_are_only_aliases():
    """The moved names exist in safe_envs/evaluation/ only as the alias packages; the library modules
    there are plain files (the sub-packages are exactly the aliases)."""
    files = {p.stem for p in ROOT.glob("*.py")}
    packages = {p.parent.name for p in ROOT.glob("*/__init__.py")}
    assert packages == set(MOVED) and not files & set(MOVED)
    assert {"runner", "policies", "stats", "certification", "summary", "io", "attackers", "plots"} <= files
