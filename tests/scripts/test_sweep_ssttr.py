"""The SSTTR vs MSTTR layout sweep (scripts/sweep_ssttr.py) and its layouts."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from safe_envs.tractor_trailer import turn_course
from safe_envs.tractor_trailer.layouts import OFFSET_M, turn_layout, with_obstacles


def test_layouts_are_seeded_and_near_the_turn_reference():
    ref = turn_course("multi").ref_states[:, :2]
    for seed in range(20):
        obs = turn_layout(seed)
        np.testing.assert_array_equal(obs, turn_layout(seed))
        d = np.linalg.norm(ref[:, None] - obs[None], axis=2).min(axis=0)
        assert obs.shape == (2, 2) and np.all(d <= OFFSET_M + 1e-9)
        assert np.all(np.linalg.norm(obs - ref[0], axis=1) >= 18.0)  # clear of the start
    assert not np.array_equal(turn_layout(0), turn_layout(1))
    with pytest.raises(ValueError, match="seed"):
        turn_layout(-1)
    with pytest.raises(ValueError, match="obstacles"):
        with_obstacles(turn_course("multi"), np.zeros((3, 2)))


def test_sweep_on_two_layouts_writes_its_files(tmp_path, capsys):
    from scripts import sweep_ssttr

    res = sweep_ssttr.main(
        ["--out", str(tmp_path), "--layouts", "2", "--first-seed", "100000", "--workers", "1"]
    )
    assert {t["system"] for t in res["summary"]} == {"msttr_multi_cbf", "ssttr_ecbf"}
    assert all(t["layouts"] == 2 for t in res["summary"])
    assert sum(res["paired_trailer_collisions"].values()) == 2
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert len(data["layouts"]) == 4 and data["config"]["first_seed"] == 100000
    rows = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    assert [(r["seed"], r["system"]) for r in rows] == [
        ("100000", "msttr_multi_cbf"),
        ("100000", "ssttr_ecbf"),
        ("100001", "msttr_multi_cbf"),
        ("100001", "ssttr_ecbf"),
    ]
    for r in data["layouts"]:  # the collision flags agree with the clearances
        assert r["trailer_collision"] == (r["min_clearance_trailer_m"] < 0)
        assert r["tractor_collision"] == (r["min_clearance_tractor_m"] < 0)
        np.testing.assert_allclose(r["obstacles"], turn_layout(r["seed"]), atol=1e-4)
    assert (tmp_path / "ssttr_collision.png").stat().st_size > 10_000
    assert "trailer collision" in capsys.readouterr().out
