"""The RL benchmark: a tiny ACC run (SAC and PPO, three settings) writes its table and files, and the
shield keeps every training episode on ACC free of violations while training without it does not."""

from __future__ import annotations

import csv
import json

import pytest

pytest.importorskip("stable_baselines3")

from scripts import bench_rl

# 0.2 s steps, 120-step episodes: the gap to the lead closes within the first episode
ACC_FAST = '{"dt": 0.2, "duration_s": 24.0}'


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_rl")
    argv = ["--envs", "acc", "--algos", "sac", "ppo", "--steps", "300", "--eval-episodes", "1"]
    argv += ["--env-kwargs", ACC_FAST, "--out", str(out), "--no-plot"]
    return out, bench_rl.main(argv)


def test_table_has_one_row_per_run_and_reference_with_every_column(tiny):
    out, doc = tiny
    rows = doc["rows"]
    runs = [(r["algo"], r["setting"]) for r in rows]
    assert runs == [
        *((a, s) for a in ("sac", "ppo") for s in bench_rl.SETTINGS),
        ("nominal", "eval only"),
        ("random", "eval only"),
    ]
    header = doc["table"].splitlines()[0]
    assert [c.strip() for c in header.strip("|").split("|")] == [c.title for c in bench_rl.COLUMNS]
    for row in rows[:6]:
        assert {c.key for c in bench_rl.COLUMNS} <= set(row)
        assert row["steps"] == 300 and row["episodes"] >= 2 and row["eval_episodes"] == 1
    assert len(doc["table"].splitlines()) == 2 + len(rows)


def test_shield_keeps_training_on_acc_safe_and_no_shield_does_not(tiny):
    _, doc = tiny
    by_run = {(r["algo"], r["setting"]): r for r in doc["rows"]}
    for algo in ("sac", "ppo"):
        for setting in ("shield", "shield+penalty"):
            row = by_run[algo, setting]
            assert row["violation_episodes"] == 0 and row["violation_steps"] == 0, (algo, setting)
            assert row["eval_on_violation_episodes"] == 0
            assert 0.0 < row["intervention_rate"] <= 1.0
        off = by_run[algo, "off"]
        assert off["violation_episodes"] > 0 and off["intervention_rate"] == 0.0
    assert by_run["ppo", "shield+penalty"]["penalty"] == bench_rl.ENVS["acc"].penalty > 0


def test_json_csv_and_markdown_are_written(tiny):
    out, doc = tiny
    saved = json.loads((out / "bench_rl.json").read_text())
    assert [r["setting"] for r in saved["rows"]] == [r["setting"] for r in doc["rows"]]
    curve = saved["training_episodes"]["acc/sac/shield"]
    assert [e["step"] for e in curve] == sorted(e["step"] for e in curve) and curve[-1]["step"] <= 300
    with open(out / "bench_rl.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == len(doc["rows"])
    assert (out / "bench_rl.md").read_text().strip() == doc["table"]


def test_config_rejects_unknown_names_and_bad_counts():
    with pytest.raises(ValueError, match="settings"):
        bench_rl.BenchRLConfig(settings=("sometimes",))
    with pytest.raises(ValueError, match="eval_episodes"):
        bench_rl.BenchRLConfig(eval_episodes=0)
    cfg = bench_rl.BenchRLConfig(envs=("acc", "tractor"), settings=("off",))
    assert cfg.runs() == [("acc", "sac", "off"), ("acc", "ppo", "off"), ("tractor", "sac", "off")]
    assert cfg.n_steps("tractor", "sac") == bench_rl.ENVS["tractor"].steps["sac"]
