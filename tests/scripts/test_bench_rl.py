"""The RL benchmark's pipeline on ACC: two methods × two seeds with tiny budgets write one JSON per run,
skip finished runs, merge into the JSON/CSV/MD files with IQM and bootstrap intervals and regenerate the
docs' marked sections; the shield keeps every training episode free of violations."""

from __future__ import annotations

import csv
import json

import pytest

pytest.importorskip("stable_baselines3")

from scripts import bench_rl

# 0.2 s steps, 120-step episodes: the gap to the lead closes within the first episode
ACC_FAST = '{"dt": 0.2, "duration_s": 24.0}'


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_rl")
    root = tmp_path_factory.mktemp("checkout")
    (root / "docs").mkdir()
    marked = f"# page\n\nbefore\n\n{bench_rl.BEGIN}\nold table\n{bench_rl.END}\n\nafter\n"
    (root / "docs" / "rl_benchmark.md").write_text(marked)
    (root / "README.md").write_text(marked)
    argv = [
        "--quick",
        "--envs",
        "acc",
        "--methods",
        "ppo",
        "ppo_shield",
        "--seeds",
        "0",
        "1",
        "--no-progress",
    ]
    argv += ["--env-kwargs", ACC_FAST, "--out", str(out), "--reps", "200", "--docs-root", str(root)]
    return out, root, argv, bench_rl.main(argv)


def test_each_run_and_reference_writes_its_json_and_a_second_call_skips_them(quick):
    out, _, argv, _ = quick
    names = sorted(p.name for p in (out / "runs").glob("*.json"))
    assert names == sorted(
        ["acc__nominal.json", "acc__random.json"]
        + [f"acc__{m}__s{s}.json" for m in ("ppo", "ppo_shield") for s in (0, 1)]
    )
    stamps = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    cfg = bench_rl.parse_config(bench_rl.BenchRLConfig, argv)
    assert bench_rl.pending(cfg) == []  # resumable: nothing left to run
    assert bench_rl.run_all(cfg) == []
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    run = json.loads((out / "runs" / "acc__ppo__s1.json").read_text())
    assert (
        run["n_envs"] == bench_rl.QUICK["ppo"]["n_envs"]
        and run["steps"] == bench_rl.QUICK["ppo"]["n_timesteps"]
    )
    assert run["eval_seeds"] == [10_000, 10_001, 10_002] and run["wall_s"] > run["train_s"] > 0
    assert len(run["eval_on"]["episodes"]) == len(run["eval_off"]["episodes"]) == 3


def test_shield_keeps_training_safe(quick):
    *_, doc = quick
    cells = {c["method"]: c for c in doc["cells"]}
    assert set(cells) == {"ppo", "ppo_shield"}
    shielded = cells["ppo_shield"]
    assert shielded["train_episodes"] >= 2 * 4  # every sub-env finished at least one episode per seed
    assert shielded["train_violation_episodes"] == 0 and shielded["train_violation_steps"] == 0
    assert shielded["eval_on_violation_episodes"] == 0
    assert shielded["train_cost_rate"]["iqm"] == 0.0
    assert 0.0 < shielded["intervention_rate"] <= 1.0
    assert cells["ppo"]["intervention_rate"] == 0.0  # no shield: any number of violations is allowed


def test_merge_writes_iqm_and_intervals_and_the_docs_sections(quick):
    out, root, _, doc = quick
    with open(out / "bench_rl.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["method"] for r in rows] == ["ppo", "ppo_shield"]
    for r in rows:
        assert r["n_seeds"] == "2"
        lo, mid, hi = (float(r[f"score_on_{k}"]) for k in ("lo", "iqm", "hi"))
        assert lo <= mid <= hi
    header = (out / "bench_rl.md").read_text().splitlines()[0]
    assert "score IQM [95 % CI], shield on" in header and "train cost rate IQM [CI]" in header
    assert (out / "bench_rl.md").read_text().strip() == doc["table"]
    saved = json.loads((out / "bench_rl.json").read_text())
    assert len(saved["runs"]) == 6 and saved["meta"]["quick"] is True
    for name in ("docs/rl_benchmark.md", "README.md"):
        text = (root / name).read_text()
        assert (
            "old table" not in text and text.startswith("# page\n\nbefore\n\n") and text.endswith("after\n")
        )
        assert "| acc | ppo_shield |" in text and "`--quick` pipeline check" in text
    assert json.loads((root / "docs" / "data" / "bench_rl.json").read_text())["meta"] == saved["meta"]
    assert (root / "docs" / "figures" / "rl_curves_acc.png").stat().st_size > 0


def test_config_rejects_unknown_names_and_overlapping_seeds():
    with pytest.raises(ValueError, match="methods"):
        bench_rl.BenchRLConfig(methods=("dqn",))
    with pytest.raises(ValueError, match="eval_seed"):
        bench_rl.BenchRLConfig(seeds=(10,), eval_seed=10_005)
    cfg = bench_rl.BenchRLConfig(envs=("tractor",), methods=("sac",))
    assert cfg.seeds == (0, 1, 2, 3, 4) and len(cfg.eval_seeds()) == 20
    assert cfg.runs()[0] == ("tractor", "sac", 0)
    assert cfg.hyperparams_of("tractor", "sac")["n_envs"] == 1
    with pytest.raises(ValueError, match="no entry"):
        bench_rl.load_hyperparams("ppo", "safe_envs/ACCHighway-v0")
    with pytest.raises(ValueError, match="exactly once"):
        bench_rl.replace_marked("no markers", "x")


def _fake(method, seed, ret_on, ret_off, cost_rate=0.0):
    block = lambda r: {"return": r, "violation_episodes": 0, "distinct": 1, "cost_rate": cost_rate}  # noqa: E731
    doc = {"env": "acc", "env_id": "safe_envs/ACC-v1", "method": method, "eval_seeds": [1, 2]}
    doc |= {"eval_on": block(ret_on), "eval_off": block(ret_off)}
    if seed is None:
        return doc
    train = {"episodes": 4, "violation_episodes": 0, "violation_steps": 0, "intervention_rate": 0.5}
    return doc | {"seed": seed, "steps": 100, "n_envs": 4, "wall_s": 2.0, "train_s": 1.0,
                  "train": train | {"cost_rate": cost_rate}}  # fmt: skip


def test_merge_normalises_by_the_references_of_the_same_shield_setting():
    runs = [_fake("nominal", None, 10.0, 20.0), _fake("random", None, 0.0, 10.0)]
    runs += [_fake("ppo_shield", s, r, r + 10.0) for s, r in enumerate((2.0, 4.0, 6.0, 8.0))]
    runs += [_fake("ppo_lag", s, 0.0, r, cost_rate=0.1 * s) for s, r in enumerate((11.0, 12.0, 13.0, 14.0))]
    doc = bench_rl.merge(runs, reps=100)
    cells = {c["method"]: c for c in doc["cells"]}
    shield = cells["ppo_shield"]
    assert shield["scores_on"] == pytest.approx([0.2, 0.4, 0.6, 0.8], abs=1e-12)
    assert shield["scores_off"] == pytest.approx([0.2, 0.4, 0.6, 0.8], abs=1e-12)  # (R+10-10)/(20-10)
    assert shield["score_on"]["iqm"] == pytest.approx(0.5, abs=1e-12)  # middle two of four
    assert shield["score_on"]["lo"] <= 0.5 <= shield["score_on"]["hi"]
    assert cells["ppo_lag"]["train_cost_rate"]["iqm"] == pytest.approx(0.15, abs=1e-12)
    # ppo_shield on (0.2, 0.4, 0.6, 0.8) vs ppo_lag off (0.1, 0.2, 0.3, 0.4): 1.5 + 3.5 + 4 + 4 of 16 pairs
    (poi,) = doc["improvement"]
    assert poi["p"] == pytest.approx(13 / 16, abs=1e-12)
