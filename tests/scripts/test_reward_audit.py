"""scripts/reward_audit.py: the cell statistics, the margin rule and a tiny audit end to end."""

from __future__ import annotations

import math

import pytest

from scripts import reward_audit as ra


def test_cell_stats_and_margin_rule():
    nom = ra.cell_stats([10.0, 12.0], [5, 5], [0.0, 1.0])
    assert nom == {
        "mean": 11.0,
        "std": math.sqrt(2.0),
        "n": 2,
        "reward_per_step": 2.2,
        "length": 5.0,
        "cost_rate": 0.1,
    }
    rnd = ra.cell_stats([2.0, 4.0], [5, 5], [0.0, 0.0])
    m = ra.margin(nom, rnd)
    assert m["gap"] == 8.0
    assert m["rel_gap"] == pytest.approx(8.0 / 11.0, abs=1e-12)
    assert m["t"] == pytest.approx(8.0 / math.sqrt(2.0 / 2 + 2.0 / 2), abs=1e-12)
    assert m["ok"]
    close = ra.margin(nom, ra.cell_stats([10.0, 11.0], [5, 5], [0, 0]))  # rel. gap 0.5/11 < 0.2
    assert not close["ok"]
    noisy = ra.margin(nom, ra.cell_stats([-30.0, 30.0], [5, 5], [0, 0]))  # t = 11 / 30.03 < 3
    assert noisy["rel_gap"] >= ra.REL_GAP_MIN and not noisy["ok"]
    assert ra.margin(nom, ra.cell_stats([11.0], [5], [0]))["gap"] == 0.0
    with pytest.raises(ValueError, match="at least one episode"):
        ra.cell_stats([], [], [])
    with pytest.raises(ValueError, match="one entry per episode"):
        ra.cell_stats([1.0], [1, 2], [0])


def test_tiny_audit_runs_every_cell_and_writes_the_table(tmp_path, monkeypatch):
    result = ra.audit(
        ["safe_envs/ACC-v2"], 2, 100000, ("nominal", "random"), {"duration_s": 0.2}, progress=False
    )
    assert len(result["episodes"]) == 2 * 2 * 2  # policies x shield settings x seeds
    assert {(c["policy"], c["shield"]) for c in result["cells"]} == {
        (p, s) for p in ("nominal", "random") for s in (True, False)
    }
    assert all(c["n"] == 2 and c["length"] == 10 for c in result["cells"])
    assert [m["shield"] for m in result["margins"]] == [True, False]
    md = ra.markdown(result, "python -m scripts.reward_audit …", "test")
    assert md.count("| ACC-v2 |") == 2 and "seeds 100000–100001" in md
