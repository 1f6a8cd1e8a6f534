"""shields.info_keys is the info contract of docs/design.md: the same keys in the same order, and a
shielded env's infos carry them with the stated dtypes and shapes."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the ids)
from shields import CBFShield
from shields import info_keys as K

DESIGN = Path(__file__).resolve().parents[2] / "docs" / "design.md"


def _tables() -> list[list[tuple[str, str]]]:
    """``(key, type column)`` rows of each table under "## The `info` contract"."""
    text = DESIGN.read_text(encoding="utf-8")
    section = text.split("## The `info` contract", 1)[1].split("\n## ", 1)[0]
    tables, rows = [], []
    for line in section.splitlines():
        match = re.match(r"^\| `([a-z_]+)` \| ([^|]*) \|", line)
        if match:
            rows.append((match.group(1), match.group(2).strip()))
        elif rows:
            tables.append(rows)
            rows = []
    if rows:
        tables.append(rows)
    return tables


def test_design_md_lists_exactly_the_keys():
    env_rows, shield_rows = _tables()
    assert [k for k, _ in env_rows] == [key.name for key in K.ENV_KEYS]
    assert [k for k, _ in shield_rows] == [key.name for key in K.SHIELD_KEYS]


def test_design_md_types_match_the_dtypes():
    """The type column names each key's dtype (``action dtype`` for ``"action"``) and its shape."""
    env_rows, shield_rows = _tables()
    for key, (_, column) in zip(K.ENV_KEYS + K.SHIELD_KEYS, env_rows + shield_rows, strict=True):
        word = "action dtype" if key.dtype == "action" else key.dtype
        assert column.startswith(word), (key.name, column)
        if key.shape.startswith("("):
            assert key.shape != "()" or "`(" not in column, (key.name, column)
            assert key.shape == "()" or f"`{key.shape}`" in column, (key.name, column)


def test_constants_are_the_names():
    keys = {key.name for key in K.ENV_KEYS + K.SHIELD_KEYS}
    constants = {v for name, v in vars(K).items() if name.isupper() and isinstance(v, str)}
    assert constants == keys and len(keys) == len(K.ENV_KEYS) + len(K.SHIELD_KEYS)


_PY_TYPES = {"float": float, "bool": (bool, np.bool_), "str": str}


def _check(info: dict, keys: tuple[K.InfoKey, ...], action_dtype: np.dtype, m: int) -> None:
    for key in keys:
        if not key.always and key.name not in info:
            continue
        value = info[key.name]
        if key.dtype in _PY_TYPES:
            assert isinstance(value, _PY_TYPES[key.dtype]), (key.name, type(value))
            continue
        dtype = action_dtype if key.dtype == "action" else np.dtype(key.dtype)
        assert isinstance(value, np.ndarray) and value.dtype == dtype, (key.name, value)
        if key.shape in ("(m,)", "action"):
            assert value.shape == (m,), (key.name, value.shape)
        else:
            assert value.ndim == 1, (key.name, value.shape)


@pytest.mark.parametrize("env_id", ["safe_envs/ACC-v2", "safe_envs/QuadrotorVIO-v2"])
def test_a_shielded_env_carries_the_keys_as_declared(env_id):
    env = CBFShield(gym.make(env_id))
    space = env.action_space
    _, info = env.reset(seed=100000)
    _check(info, K.ENV_KEYS, space.dtype, space.shape[0])
    _, _, _, _, info = env.step(space.high.copy())
    _check(info, K.ENV_KEYS, space.dtype, space.shape[0])
    _check(info, K.SHIELD_KEYS, space.dtype, space.shape[0])
    assert {key.name for key in K.ENV_KEYS if key.always} <= set(info)
    assert {key.name for key in K.SHIELD_KEYS} <= set(info)
    env.close()
