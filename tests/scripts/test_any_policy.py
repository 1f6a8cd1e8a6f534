"""The any-policy reproduction script at a tiny budget: its files, its table, serial = parallel, and the
deadlock column."""

from __future__ import annotations

import csv
import json

import gymnasium as gym
import numpy as np
import pytest

from safe_envs.evaluation import episode_stats
from scripts import reproduce_any_policy as ap
from shields import RecordSafetyStatistics
from tests.tolerance import assert_records_close

ARGV = ["--episodes", "1", "--envs", "acc-constant", "suspension-bump", "--first-seed", "100000"]


def _without_timings(rows):
    return [{k: v for k, v in r.items() if k not in ap.TIMING_KEYS} for r in rows]


def test_script_writes_its_files_and_parallel_equals_serial(tmp_path, capsys):
    summary = ap.main([*ARGV, "--out", str(tmp_path / "serial"), "--no-progress"])
    out = capsys.readouterr().out
    assert (
        "estimated" in out and "| env | policy | shield | episodes | distinct | violating episodes |" in out
    )
    assert [(r["env"], r["policy"]) for r in summary] == [
        (env, policy)
        for env in ("acc-constant", "suspension-bump")
        for policy in ("random", "max", "min", "bangbang", "adversary")
    ]
    serial = tmp_path / "serial"
    data = json.loads((serial / "any_policy.json").read_text())
    assert data["config"]["policies"] == ["random", "max", "min", "bangbang", "adversary"]
    assert data["config"]["env_cases"]["suspension-bump"]["kwargs"] == {"road": "bump"}
    episodes = data["episodes"]
    assert len(episodes) == 10 and {r["seed"] for r in episodes} == {100000}
    for row, ep in zip(data["summary"], episodes, strict=True):  # one episode per group
        assert row["episodes"] == 1 and row["steps"] == ep["l"]
        assert row["relaxed_fraction"] == pytest.approx(ep["relaxed_steps"] / ep["l"])
        assert row["violating_episodes"] == int(ep["violated"])
        assert row["collision_episodes"] == int(ep["collision"])
        assert "deadlock_episodes" not in row  # neither env reports info["deadlock"]
    with open(serial / "any_policy.csv") as fh:
        assert [r["policy"] for r in csv.DictReader(fh)][:5] == [
            "random",
            "max",
            "min",
            "bangbang",
            "adversary",
        ]
    table = (serial / "any_policy.md").read_text().splitlines()
    assert len(table) == 12 and table[2].startswith("| acc-constant | random | on | 1 |")
    assert (serial / "any_policy.png").stat().st_size > 0
    assert (serial / "any_policy_episodes.csv").stat().st_size > 0

    argv = [*ARGV, "--out", str(tmp_path / "parallel"), "--no-progress", "--workers", "2", "--chunk", "1"]
    ap.main([*argv, "--policies", "max", "bangbang", "adversary"])
    parallel = json.loads((tmp_path / "parallel" / "any_policy.json").read_text())["episodes"]
    subset = [r for r in episodes if r["policy"] in ("max", "bangbang", "adversary")]
    assert_records_close(_without_timings(parallel), _without_timings(subset))  # worker processes


def test_tasks_seeds_and_estimate():
    args = ap.Args(envs=("acc-random", "tt-turn"), episodes=5, tractor_episodes=3, first_seed=7, chunk=2)
    tasks = ap.make_tasks(args)
    seeds = {(case, policy): [] for _, case, policy, _, _, _ in tasks}
    for index, case, policy, shield, chunk, _ in tasks:
        assert shield == "on" and len(chunk) <= 2 and tasks[index][4] == chunk
        seeds[case, policy] += chunk
    assert seeds["acc-random", "adversary"] == [7, 8, 9, 10, 11]
    assert seeds["tt-turn", "random"] == [7, 8, 9]  # the tractor-trailer count
    assert len(seeds) == 10
    expected = 5 * (5 * ap.ENVS["acc-random"].est_s + 3 * ap.ENVS["tt-turn"].est_s)
    assert ap.estimate_s(args) == pytest.approx(expected)
    assert ap.estimate_s(ap.Args(envs=("acc-random",), workers=4)) == pytest.approx(
        5 * 100 * ap.ENVS["acc-random"].est_s / 4
    )
    for kwargs, match in (
        ({"envs": ("nope",)}, "unknown env cases"),
        ({"policies": ("fast",)}, "unknown policies"),
        ({"episodes": 0}, "episodes must be"),
        ({"workers": 0}, "workers must be"),
    ):
        with pytest.raises(ValueError, match=match):
            ap.Args(**kwargs)


def test_attacker_episodes_count_only_for_attackers_on_slow_cases():
    args = ap.Args(
        envs=("acc-random", "tt-turn"),
        policies=("max", "attack"),
        episodes=4,
        tractor_episodes=3,
        attacker_episodes=2,
        first_seed=100,
    )
    counts: dict[tuple[str, str], int] = {}
    for _, case, policy, _, chunk, _ in ap.make_tasks(args):
        counts[case, policy] = counts.get((case, policy), 0) + len(chunk)
    assert counts == {
        ("acc-random", "max"): 4,
        ("acc-random", "search"): 4,
        ("acc-random", "cem"): 4,
        ("tt-turn", "max"): 3,
        ("tt-turn", "search"): 2,
        ("tt-turn", "cem"): 2,
    }
    with pytest.raises(ValueError, match=r"\['search', 'cem'\] search through the shield"):
        ap.Args(policies=("attack",), shield=("on", "off"))
    with pytest.raises(ValueError, match="attacker_episodes must be >= 1, got 0"):
        ap.Args(attacker_episodes=0)


class _Stuck(gym.Env):
    """Three steps; reports ``info["deadlock"]`` (true at step ``at``) when ``report`` is set."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    def __init__(self, report: bool, at: int) -> None:
        self.report, self.at, self.k = report, at, 0

    def _info(self):
        info = {"h": np.array([1.0])}
        if self.report:
            info["deadlock"] = self.k == self.at
        return info

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.k = 0
        return np.zeros(1, np.float32), self._info()

    def step(self, action):
        self.k += 1
        return np.zeros(1, np.float32), 0.0, False, self.k == 3, self._info()


@pytest.mark.parametrize(
    ("report", "at", "expected"), [(True, 2, True), (True, 99, False), (False, 2, "absent")]
)
def test_deadlock_flag_reaches_the_episode_statistics_only_where_reported(report, at, expected):
    env = ap.RecordDeadlock(RecordSafetyStatistics(_Stuck(report, at)))
    for _ in range(2):  # the flag is per episode
        env.reset(seed=0)
        infos = [env.step(np.zeros(1, np.float32))[-1] for _ in range(3)]
        assert all(ap.STATS_KEY not in i for i in infos[:-1])
        stats = episode_stats(infos[-1])
        assert stats is not None and stats["l"] == 3
        assert stats.get("deadlock", "absent") == expected
