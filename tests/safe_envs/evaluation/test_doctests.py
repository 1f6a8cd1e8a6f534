"""The examples in safe_envs.evaluation's docstrings run (pytest's doctest collection covers only
``tests`` and ``shields``)."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["", ".config", ".policies", ".summary", ".runner", ".attackers"]


@pytest.mark.parametrize("suffix", MODULES)
def test_docstring_examples(suffix):
    module = importlib.import_module("safe_envs.evaluation" + suffix)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
