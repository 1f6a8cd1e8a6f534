"""``safe_envs.evaluation`` is the evaluation library and ``safe_envs.tools`` sits on top of it: the
library imports none of the tools, and the tools' old import paths are the very same modules."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

MOVED = ["bench", "step_bench", "throughput", "fuzz", "cli"]
LIBRARY = [
    "attackers",
    "certification",
    "config",
    "distributed",
    "io",
    "plots",
    "policies",
    "rl_attacker",
    "rl_stats",
    "runner",
    "stats",
    "summary",
]
OLD_PATHS = {f"safe_envs.evaluation.{name}" for name in MOVED}


@pytest.mark.parametrize("name", MOVED)
def test_old_path_is_the_moved_module(name):
    old = importlib.import_module(f"safe_envs.evaluation.{name}")
    new = importlib.import_module(f"safe_envs.tools.{name}")
    assert old is new
    assert getattr(importlib.import_module("safe_envs.evaluation"), name) is new


def test_evaluation_imports_no_tool():
    """No import statement in the library's modules (lazy ones inside functions included) names a tool."""
    root = Path(importlib.import_module("safe_envs.evaluation").__file__).parent
    found = {}
    for name in ["__init__", *LIBRARY]:
        tree = ast.parse((root / f"{name}.py").read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                targets = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
            elif isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                continue
            bad = [t for t in targets if t.startswith("safe_envs.tools") or t in OLD_PATHS]
            if bad:
                found.setdefault(name, []).extend(bad)
    assert found == {}


def test_every_library_module_is_listed():
    """A new module in safe_envs/evaluation/ is either library (listed here) or a tool's alias."""
    root = Path(importlib.import_module("safe_envs.evaluation").__file__).parent
    files = {p.stem for p in root.glob("*.py")} - {"__init__"}
    packages = {p.parent.name for p in root.glob("*/__init__.py")}
    assert files == set(LIBRARY)
    assert packages == set(MOVED)
