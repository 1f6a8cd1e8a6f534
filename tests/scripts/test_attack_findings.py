"""scripts/attack_findings.py: one row per episode, seeded, with the attacker's own timing."""

from __future__ import annotations

import json

from scripts import attack_findings as af


def test_rows_are_seeded_and_timed(tmp_path):
    argv = ["--envs", "acc-constant", "--policies", "search", "cem", "--episodes", "2", "--duration-s", "0.2"]
    rows = af.main([*argv, "--out", str(tmp_path / "f.json")])
    assert [(r["policy"], r["seed"], r["steps"]) for r in rows] == [
        ("search", 100000, 10),
        ("search", 100001, 10),
        ("cem", 100000, 10),
        ("cem", 100001, 10),
    ]
    assert all(r["attacker_cpu_ms_per_step"] > 0 and not r["violated"] for r in rows)
    again = af.main([*argv[:4], "--episodes", "1", "--duration-s", "0.2"])  # the same first episode
    assert again[0]["min_h"] == rows[0]["min_h"]  # exact: deterministic given the seed
    saved = json.loads((tmp_path / "f.json").read_text())
    assert saved["config"]["duration_s"] == 0.2 and len(saved["episodes"]) == 4
