"""The RL benchmark's pipeline: ``--quick`` (every env family and method, tiny budgets; CI runs it once,
here) writes one JSON per run, skips finished runs, merges into the JSON/CSV/MD files with IQM and
bootstrap intervals, the learning curves and the docs' marked sections; the shield keeps every training
episode free of violations. ``--plan`` covers the table in shards; a failed run does not stop a shard and
the merge names the missing runs."""

from __future__ import annotations

import csv
import json
import time

import pytest

pytest.importorskip("stable_baselines3")

from scripts import bench_rl

EXACT = ("acc", "suspension", "tractor")
"""Env cases whose shield's model is the env's (the quadrotor's shield reads the VIO estimate)."""


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_rl")
    root = tmp_path_factory.mktemp("checkout")
    (root / "docs").mkdir()
    marked = f"# page\n\nbefore\n\n{bench_rl.BEGIN}\nold table\n{bench_rl.END}\n\nafter\n"
    (root / "docs" / "rl_benchmark.md").write_text(marked)
    (root / "README.md").write_text(marked)
    argv = ["--quick", "--no-progress", "--out", str(out), "--reps", "200", "--docs-root", str(root)]
    t0 = time.perf_counter()
    doc = bench_rl.main(argv)
    print(f"bench_rl --quick: {time.perf_counter() - t0:.1f} s wall")
    return out, root, argv, doc


def test_each_run_and_reference_writes_its_json_and_a_second_call_skips_them(quick):
    out, _, argv, _ = quick
    names = sorted(p.name for p in (out / "runs").glob("*.json"))
    want = [f"{c}__{p}.json" for c in bench_rl.CASES for p in bench_rl.REFERENCES]
    want += [f"{c}__{m}__s0.json" for c in bench_rl.CASES for m in bench_rl.METHODS]
    want += [f"{c}__{m}__s1.json" for c in bench_rl.CASES for m in bench_rl.QUICK_BOTH_SEEDS]
    assert names == sorted(want)
    stamps = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    cfg = bench_rl.parse_config(bench_rl.BenchRLConfig, argv)
    assert bench_rl.pending(cfg) == [] and bench_rl.missing(cfg) == []  # resumable: nothing left to run
    assert bench_rl.run_all(cfg) == []
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    run = json.loads((out / "runs" / "acc__ppo__s0.json").read_text())
    assert (
        run["n_envs"] == bench_rl.QUICK["ppo"]["n_envs"]
        and run["steps"] == bench_rl.QUICK["ppo"]["n_timesteps"]
    )
    assert run["eval_seeds"] == [10_000, 10_001] and run["wall_s"] > run["train_s"] > 0
    assert len(run["eval_on"]["episodes"]) == len(run["eval_off"]["episodes"]) == 2


def test_shield_keeps_training_safe(quick):
    *_, doc = quick
    cells = {(c["env"], c["method"]): c for c in doc["cells"]}
    assert set(cells) == {(c, m) for c in bench_rl.CASES for m in bench_rl.METHODS}
    for case in EXACT:
        for method in (m for m in bench_rl.METHODS if bench_rl.METHODS[m].shield):
            cell = cells[(case, method)]
            assert cell["train_episodes"] >= 2, (case, method)  # episodes finished in training
            assert cell["train_violation_episodes"] == 0 and cell["train_violation_steps"] == 0, (
                case,
                method,
            )
            assert cell["eval_on_violation_episodes"] == 0 and cell["train_cost_rate"]["iqm"] == 0.0
    assert 0.0 < cells[("tractor", "ppo_shield")]["intervention_rate"] <= 1.0
    assert (
        cells[("tractor", "ppo")]["intervention_rate"] == 0.0
    )  # no shield: any number of violations is allowed


def test_merge_writes_iqm_intervals_improvement_curves_and_the_docs_sections(quick):
    out, root, _, doc = quick
    with open(out / "bench_rl.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["env"], r["method"]) for r in rows] == [
        (c, m) for c in bench_rl.CASES for m in bench_rl.METHODS
    ]
    for r in rows:
        assert r["n_seeds"] == ("2" if r["method"] in bench_rl.QUICK_BOTH_SEEDS else "1")
        lo, mid, hi = (float(r[f"score_on_{k}"]) for k in ("lo", "iqm", "hi"))
        assert lo <= mid <= hi
    assert [p["env"] for p in doc["improvement"]] == list(bench_rl.CASES)
    assert all(
        0.0 <= p["lo"] <= p["p"] <= p["hi"] <= 1.0 and p["n_x"] == p["n_y"] == 2 for p in doc["improvement"]
    )
    header = (out / "bench_rl.md").read_text().splitlines()[0]
    assert "score IQM [95 % CI], shield on" in header and "train cost rate IQM [CI]" in header
    assert (out / "bench_rl.md").read_text().strip() == doc["table"]
    saved = json.loads((out / "bench_rl.json").read_text())
    n_runs = len(bench_rl.CASES) * (
        len(bench_rl.METHODS) + len(bench_rl.QUICK_BOTH_SEEDS) + len(bench_rl.REFERENCES)
    )
    assert len(saved["runs"]) == n_runs and saved["meta"]["quick"] is True and saved["meta"]["missing"] == []
    for name in ("docs/rl_benchmark.md", "README.md"):
        text = (root / name).read_text()
        assert (
            "old table" not in text and text.startswith("# page\n\nbefore\n\n") and text.endswith("after\n")
        )
        assert "| acc | ppo_shield |" in text and "`--quick` pipeline check" in text
        assert "| tractor | sac_shield_penalty |" in text
    assert json.loads((root / "docs" / "data" / "bench_rl.json").read_text())["meta"] == saved["meta"]
    for case in bench_rl.CASES:
        assert (root / "docs" / "figures" / f"rl_curves_{case}.png").stat().st_size > 0


def test_config_rejects_unknown_names_and_overlapping_seeds():
    with pytest.raises(ValueError, match="methods"):
        bench_rl.BenchRLConfig(methods=("dqn",))
    with pytest.raises(ValueError, match="eval_seed"):
        bench_rl.BenchRLConfig(seeds=(10,), eval_seed=10_005)
    cfg = bench_rl.BenchRLConfig(envs=("tractor",), methods=("sac",))
    assert cfg.seeds == (0, 1, 2, 3, 4) and len(cfg.eval_seeds()) == 20
    assert len(bench_rl.BenchRLConfig(quick=True, seeds=(0, 1)).runs()) == 2 * len(bench_rl.CASES) * len(
        bench_rl.METHODS
    )  # --seeds given: every method on each
    assert cfg.runs()[0] == ("tractor", "sac", 0)
    assert cfg.hyperparams_of("tractor", "sac")["n_envs"] == 1
    with pytest.raises(ValueError, match="no entry"):
        bench_rl.load_hyperparams("ppo", "safe_envs/ACCHighway-v0")
    with pytest.raises(ValueError, match="exactly once"):
        bench_rl.replace_marked("no markers", "x")


def _fake(method, seed, ret_on, ret_off, cost_rate=0.0):
    block = lambda r: {"return": r, "violation_episodes": 0, "distinct": 1, "cost_rate": cost_rate}  # noqa: E731
    doc = {"env": "acc", "env_id": "safe_envs/ACC-v2", "method": method, "eval_seeds": [1, 2]}
    doc |= {"eval_on": block(ret_on), "eval_off": block(ret_off)}
    if seed is None:
        return doc
    train = {"episodes": 4, "violation_episodes": 0, "violation_steps": 0, "intervention_rate": 0.5}
    return doc | {"seed": seed, "steps": 100, "n_envs": 4, "wall_s": 2.0, "train_s": 1.0,
                  "train": train | {"cost_rate": cost_rate}}  # fmt: skip


def test_merge_normalises_by_the_references_of_the_same_shield_setting():
    runs = [_fake("nominal", None, 10.0, 20.0), _fake("random", None, 0.0, 10.0)]
    runs += [_fake("ppo_shield", s, r, r + 10.0) for s, r in enumerate((2.0, 4.0, 6.0, 8.0))]
    runs += [_fake("ppo_lag", s, 0.0, r, cost_rate=0.1 * s) for s, r in enumerate((1.0, 2.0, 3.0, 4.0))]
    doc = bench_rl.merge(runs, reps=100)
    cells = {c["method"]: c for c in doc["cells"]}
    shield = cells["ppo_shield"]
    assert shield["scores_on"] == pytest.approx([0.2, 0.4, 0.6, 0.8], abs=1e-12)
    assert shield["scores_off"] == pytest.approx([0.2, 0.4, 0.6, 0.8], abs=1e-12)  # (R+10-10)/(20-10)
    assert shield["score_on"]["iqm"] == pytest.approx(0.5, abs=1e-12)  # middle two of four
    assert shield["score_on"]["lo"] <= 0.5 <= shield["score_on"]["hi"]
    assert cells["ppo_lag"]["train_cost_rate"]["iqm"] == pytest.approx(0.15, abs=1e-12)
    # ppo_shield on (0.2, 0.4, 0.6, 0.8) vs ppo_lag's removed returns on the same (shield-on) scale
    # (0.1, 0.2, 0.3, 0.4): 1.5 + 3.5 + 4 + 4 of 16 pairs. On the removed references' own scale they
    # would be (-0.9 … -0.6) and the probability 1: the comparison must use one scale.
    (poi,) = doc["improvement"]
    assert poi["p"] == pytest.approx(13 / 16, abs=1e-12)


def test_merge_leaves_a_score_undefined_where_nominal_does_not_beat_random():
    runs = [_fake("nominal", None, 10.0, 5.0), _fake("random", None, 0.0, 6.0)]  # removed: nominal < random
    runs += [_fake("ppo_shield", s, r, r) for s, r in enumerate((2.0, 4.0, 6.0))]
    (cell,) = bench_rl.merge(runs, reps=50)["cells"]
    assert cell["score_on"]["iqm"] == pytest.approx(0.4, abs=1e-12)
    assert cell["inverted_off"] and not cell["inverted_on"]
    assert cell["score_off"]["n"] == 0 and cell["score_off"]["iqm"] is None
    assert bench_rl._row(cell)["score_off"] == "n/a: nominal ≤ random"


def _rows(rate=1000.0, eval_s=0.5):
    rows = [{"env": c, "method": "references", "nominal_cpu_s_per_episode": 1.0, "random_cpu_s_per_episode": 0.5}
            for c in bench_rl.CASES]  # fmt: skip
    rows += [
        {"env": c, "method": m, "build_cpu_s": 2.0, "steps_per_cpu_s": rate, "eval_cpu_s_per_episode": eval_s}
        for c in bench_rl.CASES
        for m in bench_rl.METHODS
    ]
    return rows


def test_plan_covers_the_table_once_in_shards_under_the_limit():
    cfg = bench_rl.BenchRLConfig(shard_hours=0.5)
    rows = _rows()
    est = bench_rl.estimate(cfg, rows)
    steps = cfg.hyperparams_of("acc", "ppo")["n_timesteps"]
    assert est[("acc", "ppo")] == pytest.approx(2.0 + steps / 1000.0 + 40 * 0.5, rel=1e-12)
    assert est[("acc", "references")] == pytest.approx(40 * 1.5, rel=1e-12)
    shards = bench_rl.plan(cfg, rows)
    covered = []
    for s in shards:
        # every shard's own command parses back into the runs it estimates
        argv = s.command("OUT").split()[3:]
        sub = bench_rl.parse_config(bench_rl.BenchRLConfig, argv)
        assert sub.envs == (s.env,) and sub.seeds == s.seeds and sub.out == "OUT"
        covered += sub.runs()
        runs_s = sum(est[(s.env, m)] for m in s.methods) * len(s.seeds)
        if len(s.methods) > 1 or len(s.seeds) > 1:  # one run alone may exceed the limit, nothing more
            assert runs_s <= 0.5 * 3600 + 1e-9
    assert sorted(covered) == sorted(cfg.runs())  # every run of the table, once
    assert sum(s.seconds for s in shards) == pytest.approx(
        sum(est[(c, m)] * 5 for c in bench_rl.CASES for m in bench_rl.TABLE_METHODS)
        + sum(est[(c, "references")] for c in bench_rl.CASES),
        rel=1e-12,
    )
    with pytest.raises(ValueError, match="no throughput measurement"):
        bench_rl.plan(cfg, rows[1:])


def test_merge_reports_missing_runs_and_a_failed_run_does_not_stop_the_others(tmp_path, monkeypatch):
    cfg = bench_rl.BenchRLConfig(envs=("acc",), methods=("ppo", "ppo_lag"), seeds=(0, 1), out=str(tmp_path))
    calls = []

    def fake_train(cfg, case, method, seed):
        calls.append((method, seed))
        if (method, seed) == ("ppo", 1):
            raise FloatingPointError("diverged")
        return _fake(method, seed, 1.0, 1.0)

    monkeypatch.setattr(bench_rl, "train_run", fake_train)
    monkeypatch.setattr(
        bench_rl, "reference_run", lambda cfg, case, p: _fake(p, None, float(p == "nominal"), 1.0)
    )
    with pytest.raises(RuntimeError, match=r"1 runs failed.*acc__ppo__s1"):
        bench_rl.run_all(cfg)
    assert calls == [("ppo", 0), ("ppo", 1), ("ppo_lag", 0), ("ppo_lag", 1)]
    assert "FloatingPointError: diverged" in (tmp_path / "runs" / "acc__ppo__s1.failed").read_text()
    assert bench_rl.missing(cfg) == ["acc__ppo__s1"]
    assert [r[1:] for r in bench_rl.pending(cfg)] == [("ppo", 1)]  # the resumed shard reruns only it
