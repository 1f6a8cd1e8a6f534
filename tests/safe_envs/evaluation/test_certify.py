"""certify's stopping rule, its cap, the batched path against the serial one, and the CLI's certify mode."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from safe_envs.evaluation import certification as certify_mod
from safe_envs.evaluation.certification import certify
from safe_envs.evaluation.stats import upper_bound
from safe_envs.tools import cli
from tests.compat import requires_gymnasium_1

ACC = "safe_envs/ACC-v2"


# ---------------------------------------------------------------- certify
def _fake_stats(violated: bool) -> dict:
    return {"violated": violated, "collision": violated, "relaxed_steps": 0, "l": 5, "r": 1.0}


def test_certify_stops_at_the_first_violation(monkeypatch):
    calls = []

    def fake_run_episode(env, policy, seed):
        calls.append(seed)
        stats = {**_fake_stats(seed in (13, 15)), "min_h": float(seed), "violation_steps": 0}
        return type("R", (), {"stats": {**stats, "mean_correction": 0.0}})()

    monkeypatch.setattr(certify_mod, "run_episode", fake_run_episode)
    r = certify(ACC, "nominal", 0.01, first_seed=10, batch_size=1, progress=False)
    assert (r.verdict, r.violating_seed, r.episodes, r.violating_episodes) == ("refuted", 13, 4, 1)
    assert calls == [10, 11, 12, 13]
    assert r.bound == upper_bound(1, 4) and r.collision_episodes == 1


@requires_gymnasium_1
def test_certify_stops_at_the_first_violation_of_a_batch(monkeypatch):
    batches = []

    def fake_batch(env_id, policy, shield, seeds, *args):
        batches.append(list(seeds))
        return [
            {**_fake_stats(s in (7, 9)), "min_h": 1.0, "violation_steps": 0, "mean_correction": 0.0}
            for s in seeds
        ]

    monkeypatch.setattr(certify_mod, "_batched_episodes", fake_batch)
    r = certify(ACC, "random", 0.01, batch_size=4, progress=False)
    assert batches == [[0, 1, 2, 3], [4, 5, 6, 7]]  # stops after the batch holding seed 7
    assert (r.verdict, r.violating_seed, r.episodes, r.batched, r.batch_size) == ("refuted", 7, 8, True, 4)


def test_certify_refutes_the_unshielded_env_and_certifies_the_shielded_one():
    # the fixed start: full throttle hits the constant-speed lead within 8 s without the shield
    kw = {"duration_s": 8.0, "randomize_start": False}
    for batch in (1, 3):  # serial, and batched where gymnasium has the vector API
        off = certify(ACC, "max", 0.3, shield=False, env_kwargs=kw, batch_size=batch, progress=False)
        assert (off.verdict, off.violating_seed, off.episodes) == ("refuted", 0, 1)
        assert off.batched == (batch > 1 and certify_mod.has_batched_env(ACC))
    on = certify(ACC, "max", 0.3, env_kwargs={"duration_s": 1.0, "randomize_start": False}, progress=False)
    assert (on.verdict, on.episodes, on.distinct_episodes) == ("certified", 9, 1)
    assert on.bound == upper_bound(0, 9) < 0.3 <= upper_bound(0, 8)
    assert "**certified** p < 0.3" in on.markdown() and "1 distinct" in on.markdown()


def test_certify_with_a_cap_reports_not_certified():
    r = certify(ACC, "max", 0.01, max_episodes=3, env_kwargs={"duration_s": 0.5}, progress=False)
    assert (r.verdict, r.episodes, r.needed, r.bound) == ("not certified", 3, 299, upper_bound(0, 3))
    assert "not certified" in r.markdown()


@requires_gymnasium_1
def test_batched_episodes_equal_the_serial_ones():
    kw = {"duration_s": 2.0, "lead_profile": "random", "randomize_start": True}
    serial = [
        certify_mod.run_episode(certify_mod.make_run_env(ACC, True, env_kwargs=kw), "random", s).stats
        for s in (100000, 100001, 100002)
    ]
    batched = certify_mod._batched_episodes(ACC, "random", True, [100000, 100001, 100002], "auto", kw, {})
    for a, b in zip(serial, batched, strict=True):
        assert (a["l"], a["violated"], a["relaxed_steps"]) == (b["l"], b["violated"], b["relaxed_steps"])
        np.testing.assert_allclose(b["min_h"], a["min_h"], rtol=1e-9)
        np.testing.assert_allclose(b["mean_correction"], a["mean_correction"], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"p": 1.5}, ValueError, r"p must be in \(0, 1\)"),
        ({"p": 0.1, "max_episodes": 0}, ValueError, "max_episodes must be >= 1, got 0"),
        ({"p": 0.1, "batch_size": 2.5}, TypeError, "batch_size must be an integer"),
        ({"p": 0.1, "first_seed": -1}, ValueError, "first_seed must be >= 0"),
        ({"p": 0.1, "shield": False, "shield_kwargs": {"margin": 0.1}}, ValueError, "need shield=True"),
    ],
)
def test_certify_argument_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        certify(ACC, "max", progress=False, **kwargs)


def test_cli_certify_writes_json_and_markdown(tmp_path, capsys):
    argv = ["--certify", "0.5", "--policies", "max", "--shield", "on", "--seed0", "100000"]
    cli.evaluate_main([*argv, "--env-kwargs", '{"duration_s": 0.5}', "--no-progress", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert "`safe_envs/ACC-v2`" in out and "**certified** p < 0.5" in out
    (result,) = json.loads((tmp_path / "certify.json").read_text())["results"]
    assert (result["verdict"], result["episodes"], result["first_seed"]) == ("certified", 5, 100000)
    assert (tmp_path / "certify.md").read_text().startswith("- `safe_envs/ACC-v2`")


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--certify", "1.5"], r"certify must be a per-episode violation probability in \(0, 1\)"),
        (["--certify", "0.1", "--executor", "ray"], "executor must be 'serial'"),
        (["--certify", "0.1", "--max-episodes", "0"], "max_episodes must be >= 1, got 0"),
        (["--confidence", "1"], r"confidence must be in \(0, 1\)"),
        (["--certify", "x"], "invalid float value"),
    ],
)
def test_cli_argument_errors_are_one_line(argv, match, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.evaluate_main([*argv, "--no-progress"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    (line,) = [x for x in err.splitlines() if "error:" in x]
    assert re.search(match, line), line


def test_certify_runs_an_attacker_episode_by_episode():
    r = certify(ACC, "search", 0.5, env_kwargs={"duration_s": 0.5}, batch_size=1000, progress=False)
    assert (r.verdict, r.episodes, r.batched, r.batch_size) == ("certified", 5, False, 1)
    assert "serial" in r.markdown()
