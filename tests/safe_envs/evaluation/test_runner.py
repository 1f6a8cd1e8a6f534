"""run_episode against a hand-written rollout; the grid's order and records; episode_stats."""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.evaluation.runner import STATS_KEY, episode_stats, make_run_env, run_episode, run_grid

ACC = "safe_envs/ACC-v2"
SHORT = {"dt": 0.2, "duration_s": 24.0}  # 120 coarse steps: the max policy reaches the braking barrier
TIMING = ("t", "mean_solve_time_s")  # wall-clock entries differ between two runs


def _hand_rollout(seed: int):
    env = make_run_env(ACC, shield=True, env_kwargs=SHORT)
    _, info = env.reset(seed=seed)
    hs, ret, steps = [info["h"].copy()], 0.0, 0
    while True:
        _, r, term, trunc, info = env.step(env.action_space.high.copy())
        hs.append(info["h"].copy())
        ret += float(r)
        steps += 1
        if term or trunc:
            env.close()
            return steps, ret, info[STATS_KEY], np.array(hs)


def test_run_episode_matches_a_hand_rollout():
    steps, ret, stats, hs = _hand_rollout(seed=4)
    env = make_run_env(ACC, shield=True, env_kwargs=SHORT)
    res = run_episode(env, "max", seed=4, record=True)
    assert res.steps == steps == 120 and res.seed == 4
    assert res.episode_return == pytest.approx(ret, abs=0.0)
    assert {k: v for k, v in res.stats.items() if k not in TIMING} == {
        k: v for k, v in stats.items() if k not in TIMING
    }
    trace = res.trace()
    np.testing.assert_array_equal(trace.h, hs)
    np.testing.assert_array_equal(trace.t, np.arange(steps + 1))
    assert trace.u.shape == trace.u_req.shape == (steps, 1)
    assert np.all(trace.u_req == 1.0) and np.all(trace.u <= 1.0)
    assert np.any(trace.u < trace.u_req)  # the shield brakes the max policy
    assert len(res.infos) == steps + 1 and res.final_info is res.infos[-1]
    env.close()


def test_on_step_sees_every_step_as_recorded():
    """The callback gets (t, obs, action, reward, info) of each step in order; the rewards sum to the
    return and the infos and actions are the recorded ones."""
    env = make_run_env(ACC, shield=True, env_kwargs=SHORT)
    seen = []
    res = run_episode(
        env, "max", seed=4, record=True, on_step=lambda t, o, a, r, i: seen.append((t, o, a, r, dict(i)))
    )
    assert [t for t, *_ in seen] == list(range(res.steps)) and res.steps == 120 and not res.stopped
    assert sum(r for *_, r, _ in seen) == pytest.approx(res.episode_return, abs=1e-9)
    for (_, _, a, _, info), recorded_a, recorded in zip(seen, res.actions, res.infos[1:], strict=True):
        np.testing.assert_array_equal(a, recorded_a)
        np.testing.assert_array_equal(info["h"], recorded["h"])
    env.close()


class _Watched:
    """The max policy, keeping every observation it is given."""

    name = "watched"

    def __init__(self, high):
        self.high, self.observed = high, []

    def reset(self, seed=None):
        self.observed.clear()

    def __call__(self, observation, info):
        self.observed.append(np.array(observation, copy=True))
        return self.high.copy()


def test_on_step_observation_is_the_next_one_the_policy_sees():
    env = make_run_env(ACC, shield=True, env_kwargs=SHORT)
    policy, after = _Watched(env.action_space.high), []
    res = run_episode(env, policy, seed=4, on_step=lambda t, o, *_: after.append(np.array(o, copy=True)))
    assert len(after) == len(policy.observed) == res.steps
    np.testing.assert_array_equal(np.array(after[:-1]), np.array(policy.observed[1:]))
    env.close()


def test_on_step_returning_true_stops_the_episode():
    env = make_run_env(ACC, shield=True, env_kwargs=SHORT)
    res = run_episode(env, "max", seed=4, record=True, on_step=lambda t, *_: t == 4)
    assert res.steps == 5 and res.stopped and len(res.infos) == 6
    with pytest.raises(TypeError, match="on_step must be a callable"):
        run_episode(env, "max", seed=4, on_step=3)  # type: ignore[arg-type]
    env.close()


def test_unrecorded_episode_keeps_no_infos():
    env = make_run_env(ACC, shield=False, env_kwargs={"duration_s": 0.2})
    res = run_episode(env, "zero", seed=0)
    assert res.infos == [] and res.stats is not None and res.stats["l"] == 10
    with pytest.raises(ValueError, match="record=False"):
        res.trace()


def test_episode_stats_is_the_one_reader():
    assert episode_stats({}) is None
    stats = {"violated": True}
    got = episode_stats({STATS_KEY: stats})
    assert got == stats and got is not stats


def test_grid_order_rows_and_records():
    rec = (ACC, "max", "on", 1)
    grid = run_grid(
        [ACC],
        ["zero", "max"],
        ("off", "on"),
        (0, 1),
        env_kwargs={"duration_s": 0.2},
        record=[rec],
        progress=False,
    )
    keys = [(r["env"], r["policy"], r["shield"], r["seed"]) for r in grid.rows]
    assert keys == [(ACC, p, s, k) for p in ("zero", "max") for s in ("off", "on") for k in (0, 1)]
    assert list(grid.recorded) == [rec] and grid.recorded[rec].seed == 1
    assert all("violated" in r and "min_h" in r for r in grid.rows)
    with pytest.raises(ValueError, match="'on' and/or 'off'"):
        run_grid([ACC], ["max"], ("yes",), (0,), progress=False)


def test_module_prefixed_ids_import_their_module_as_gym_make_does(tmp_path, monkeypatch):
    """``--env my_module:Id`` (scripts/train.py): the module registers the id when imported."""
    import gymnasium as gym

    from safe_envs.evaluation.runner import check_env_ids, env_arguments, registered_id

    (tmp_path / "my_bench_envs.py").write_text(
        "import gymnasium as gym\n"
        "gym.register('MyShortACC-v0', entry_point='safe_envs.acc:ACCEnv', kwargs={'duration_s': 2.0})\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        assert registered_id("my_bench_envs:MyShortACC-v0") == "MyShortACC-v0"
        assert check_env_ids(["my_bench_envs:MyShortACC-v0"]) == ("my_bench_envs:MyShortACC-v0",)
        assert "nominal_info" in env_arguments("my_bench_envs:MyShortACC-v0")
        with pytest.raises(ValueError, match="unknown env ids"):
            check_env_ids(["my_bench_envs:Nope-v0"])
    finally:
        gym.registry.pop("MyShortACC-v0", None)
