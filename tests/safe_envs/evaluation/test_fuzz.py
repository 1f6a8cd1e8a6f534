"""Smoke test of ``safe-envs-fuzz`` at a tiny budget, and its unsafe-output check."""

from __future__ import annotations

import json

import numpy as np
import pytest

from safe_envs.tools.fuzz import COUNTS, FuzzConfig, _check, fuzz, fuzz_main


def test_fuzz_smoke_every_env(tmp_path, capsys):
    out = tmp_path / "fuzz.json"
    fuzz_main(["--steps", "800", "--chunk", "100", "--no-progress", "--out", str(out)])
    table = capsys.readouterr().out
    assert "total" in table and "unsafe" in table
    data = json.loads(out.read_text())
    total = data["rows"][-1]
    assert total["env"] == "total" and total["cases"] >= 800
    assert total["unsafe"] == 0 and total["errors"] == 0
    assert total["rejections"] > 0 and total["invalid_input"] > 0 and total["optimal"] > 0
    for row in data["rows"][:-1]:
        statuses = sum(row[k] for k in ("optimal", "relaxed", "infeasible", "solver_error", "invalid_input"))
        assert statuses + row["rejections"] + row["errors"] == row["cases"]


def test_fuzz_csv_and_config_errors(tmp_path):
    out = tmp_path / "fuzz.csv"
    rows = fuzz(FuzzConfig(envs=("safe_envs/ACC-v2",), steps=50, chunk=25, progress=False, out=str(out)))
    assert [r["env"] for r in rows] == ["safe_envs/ACC-v2", "total"]
    assert set(COUNTS) <= set(rows[0])
    assert out.read_text().splitlines()[0].startswith("env,cases")
    with pytest.raises(ValueError, match="steps"):
        FuzzConfig(steps=0)
    with pytest.raises(ValueError, match="corrupt"):
        FuzzConfig(corrupt=2.0)
    with pytest.raises(ValueError, match="unknown env"):
        FuzzConfig(envs=("nope-v0",))


def test_unsafe_check_is_independent_of_the_status_claims():
    A, b = np.array([[1.0]]), np.array([0.5])
    assert _check(np.array([0.5]), "optimal", 0.0, (A, b))
    assert not _check(np.array([0.6]), "optimal", 0.0, (A, b))
    assert _check(np.array([0.6]), "relaxed", 0.1, (A, b))
    assert not _check(np.array([0.7]), "relaxed", 0.1, (A, b))
    assert not _check(np.array([np.nan]), "invalid_input", 0.0, None)
    assert _check(np.array([0.9]), "infeasible", 0.0, (A, b))
