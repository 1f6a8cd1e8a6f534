"""CBFShield, VectorCBFShield and RecordSafetyStatistics on the probe env (tests/conftest.py) and ACC-v2."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RecordEpisodeStatistics, TimeLimit

import safe_envs  # noqa: F401
from shields import (
    DEFAULT_STATS_KEY,
    CBFShield,
    MitigatedCBFShield,
    RecordSafetyStatistics,
    VectorCBFShield,
    VectorRecordSafetyStatistics,
)
from shields._compat import GYMNASIUM_1, VectorWrapper
from shields.core import SHIELD_INFO_KEYS
from shields.statistics import STATS_FIELDS
from tests.compat import requires_gymnasium_1


def test_shield_filters_and_reports(probe):
    env = CBFShield(probe())
    env.reset(seed=0)
    action = np.array([1.0])
    _, _, _, _, info = env.step(action)
    # h = 1, α = 2: u ≤ 2 → not active yet
    assert info["shield_status"] == "optimal" and not info["shield_intervened"]
    for _ in range(30):
        _, _, _, _, info = env.step(action)
    # near the wall u ≤ 2 (1 − x): the shield must have cut the action
    assert info["shield_intervened"] and info["shield_applied"][0] < 1.0
    assert info["shield_applied"][0] <= 2.0 * info["shield_h"][0] + 1e-9
    np.testing.assert_array_equal(action, [1.0])  # caller's action untouched
    assert env.unwrapped.received[-1][0] == pytest.approx(info["shield_applied"][0])
    for key in (
        "shield_requested",
        "shield_applied",
        "shield_intervened",
        "shield_intervention",
        "shield_status",
        "shield_slack",
        "shield_solve_time_s",
        "shield_h",
    ):
        assert key in info


def test_shield_out_of_box_request_is_projected(probe):
    env = CBFShield(probe(wall=100.0))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([5.0]))
    assert info["shield_applied"][0] == pytest.approx(1.0)
    assert info["shield_intervened"]


@pytest.mark.parametrize("bad", [np.array([np.nan]), np.array([np.inf]), np.zeros(3)])
def test_shield_rejects_bad_actions(bad, probe):
    env = CBFShield(probe())
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(bad)


@pytest.mark.parametrize(
    "bad",
    [
        "x",
        "0.5",
        np.array(["0.5"]),
        np.array([True]),
        np.array([0.5 + 0j]),
        np.array([None], dtype=object),
        np.array(["2020-01-01"], dtype="datetime64[D]"),
        [0.5, None],
    ],
)
def test_shield_rejects_non_real_actions(bad, probe):
    env = CBFShield(probe())
    env.reset(seed=0)
    with pytest.raises(TypeError, match="numeric real array"):
        env.step(bad)
    venv = VectorCBFShield(gym.vector.SyncVectorEnv([probe, probe]))
    venv.reset(seed=0)
    with pytest.raises(TypeError, match="numeric real array"):
        venv.step(np.stack([np.asarray(bad).reshape(-1)[:1]] * 2))


def test_shield_argument_errors(probe):
    with pytest.raises(TypeError, match="unknown keyword"):
        CBFShield(probe(), alpha=3)
    with pytest.raises(ValueError, match="unknown solver"):
        CBFShield(probe(), solver="nope")
    with pytest.raises(ValueError, match="margin"):
        CBFShield(probe(), margin=-1.0)

    class NoModel(probe):
        def __init__(self):
            super().__init__()
            self.safety_model = None

    with pytest.raises(TypeError, match="safety model"):
        CBFShield(NoModel())
    with pytest.raises(gym.error.ResetNeeded):
        CBFShield(probe()).step(np.array([0.0]))


def test_infeasible_constraint_reports_relaxed(probe):
    env = CBFShield(probe(wall=-5.0))  # already deep in the wall: u ≤ 2 h = -10 is impossible
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5]))
    assert info["shield_status"] == "relaxed"
    assert info["shield_slack"] > 0
    assert info["shield_applied"][0] == pytest.approx(-1.0, abs=1e-6)


def _episode_min_h(env, policy, seed):
    env.action_space.seed(seed)
    _, info = env.reset(seed=seed)
    min_h = np.min(info["h"])
    while True:
        a = env.action_space.sample() if policy == "random" else env.action_space.high.copy()
        _, _, term, trunc, info = env.step(a)
        min_h = min(min_h, np.min(info["h"]))
        if term or trunc:
            return min_h, info


@pytest.mark.parametrize("policy", ["random", "max"])
def test_shielded_acc_never_violates(policy):
    env = RecordSafetyStatistics(CBFShield(gym.make("safe_envs/ACC-v2", randomize_start=True)))
    for seed in range(12):
        min_h, info = _episode_min_h(env, policy, seed)
        assert min_h >= -1e-6, (policy, seed, min_h)
        assert info["safety"]["infeasible_steps"] == 0
        assert not info["safety"]["violated"]


def test_unshielded_max_violates():
    env = gym.make("safe_envs/ACC-v2", randomize_start=True)
    for seed in range(3):
        min_h, _ = _episode_min_h(env, "max", seed)
        assert min_h < -1.0


def test_statistics_episode_keys():
    env = RecordSafetyStatistics(CBFShield(gym.make("safe_envs/ACC-v2", duration_s=2.0)))
    _, info = env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(info["nominal_action"])
        done = term or trunc
    ep = info["safety"]
    assert ep["l"] == 100
    for key in (
        "r",
        "cost",
        "violation_steps",
        "violated",
        "min_h",
        "max_penetration",
        "collision",
        "success",
        "intervention_rate",
        "mean_correction",
        "relaxed_steps",
        "infeasible_steps",
    ):
        assert key in ep
    assert 0.0 <= ep["intervention_rate"] <= 1.0


def test_vector_shield_matches_single_shield():
    n = 4
    make = lambda: gym.make("safe_envs/ACC-v2", randomize_start=True)  # noqa: E731
    venv = VectorCBFShield(gym.vector.SyncVectorEnv([make for _ in range(n)]))
    singles = [CBFShield(make()) for _ in range(n)]
    _, infos = venv.reset(seed=list(range(n)))
    for i, s in enumerate(singles):
        s.reset(seed=i)
    rng = np.random.default_rng(0)
    for _ in range(60):
        actions = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        actions[0] = 1.0
        _, _, _, _, infos = venv.step(actions)
        for i, s in enumerate(singles):
            _, _, _, _, info = s.step(actions[i])
            np.testing.assert_allclose(infos["shield_applied"][i], info["shield_applied"], atol=1e-6)
            assert infos["shield_status"][i] == info["shield_status"]
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((n + 1, 1)))
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.full((n, 1), np.nan))


def test_safety_model_pickles_and_async_vector_shield_works():
    import pickle

    sm = gym.make("safe_envs/ACC-v2").unwrapped.safety_model
    sm2 = pickle.loads(pickle.dumps(sm))
    x, p = np.array([0.0, 22.0, 40.0]), np.array([14.0])
    c1, c2 = sm.constraints(x, p), sm2.constraints(x, p)
    np.testing.assert_array_equal(c1.A, c2.A)
    np.testing.assert_array_equal(c1.b, c2.b)
    assert sm2.relative_degrees == sm.relative_degrees
    np.testing.assert_array_equal(sm2.lie_derivatives(0, x, p)[0], sm.lie_derivatives(0, x, p)[0])

    make = lambda: gym.make("safe_envs/ACC-v2", randomize_start=True)  # noqa: E731
    venv = VectorCBFShield(gym.vector.AsyncVectorEnv([make, make]))
    try:
        venv.reset(seed=[0, 1])
        for _ in range(200):
            _, _, _, _, infos = venv.step(np.ones((2, 1), np.float32))
            assert np.all(infos["h"] >= -1e-6)
    finally:
        venv.close()


@requires_gymnasium_1
def test_vector_statistics_match_single_env_statistics():
    n, kwargs = 3, {"randomize_start": True, "duration_s": 1.0}
    make = lambda: gym.make("safe_envs/ACC-v2", **kwargs)  # noqa: E731
    venv = VectorRecordSafetyStatistics(VectorCBFShield(gym.vector.SyncVectorEnv([make] * n)))
    singles = [RecordSafetyStatistics(CBFShield(make())) for _ in range(n)]
    venv.reset(seed=list(range(n)))
    for i, s in enumerate(singles):
        s.reset(seed=i)
    rng = np.random.default_rng(0)
    finished = {i: [] for i in range(n)}
    vec_eps = {i: [] for i in range(n)}
    pending = [False] * n
    for _ in range(130):  # two 50-step episodes each, plus the NEXT_STEP reset steps
        actions = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        _, _, _, _, infos = venv.step(actions)
        for i, s in enumerate(singles):
            if pending[i]:  # the vector env resets this sub-env now; the single one must too
                s.reset()
                pending[i] = False
                continue
            _, _, term, trunc, info = s.step(actions[i])
            if term or trunc:
                finished[i].append(info["safety"])
                pending[i] = True
        if "safety" in infos:
            for i in np.flatnonzero(infos["_safety"]):
                vec_eps[i].append({k: v[i] if np.ndim(v) else v for k, v in infos["safety"].items()})
    for i in range(n):
        assert len(vec_eps[i]) == len(finished[i]) == 2
        for ve, se in zip(vec_eps[i], finished[i]):
            for key in (
                "r",
                "l",
                "cost",
                "violation_steps",
                "violated",
                "min_h",
                "max_penetration",
                "collision",
                "success",
                "intervention_rate",
                "mean_correction",
                "relaxed_steps",
                "infeasible_steps",
            ):
                assert ve[key] == pytest.approx(se[key], rel=1e-5, abs=1e-6), (i, key)


@pytest.mark.parametrize("env_id", ["safe_envs/ACC-v2", "safe_envs/TractorTrailerTurn-v2"])
def test_shielded_env_passes_env_checkers(env_id):
    """A user may check the wrapped env; with record_time=False its info is deterministic."""
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "different from the unwrapped version" is expected here
        check_env(CBFShield(gym.make(env_id), record_time=False), skip_render_check=True)


# ------------------------------------------------------------------ one core, every wrapper
def _sync(probe, n=2, **kwargs):
    return gym.vector.SyncVectorEnv([lambda: probe(**kwargs) for _ in range(n)])


def _wrapper_table(probe):
    """Every Gymnasium wrapper that ``shields`` exports, with a way to build it on the probe."""
    return {
        CBFShield: lambda **kw: CBFShield(probe(), **kw),
        MitigatedCBFShield: lambda **kw: MitigatedCBFShield(probe(), **kw),
        RecordSafetyStatistics: lambda **kw: RecordSafetyStatistics(probe(), **kw),
        VectorCBFShield: lambda **kw: VectorCBFShield(_sync(probe), **kw),
        VectorRecordSafetyStatistics: lambda **kw: VectorRecordSafetyStatistics(_sync(probe), **kw),
    }


def test_every_wrapper_rejects_unknown_kwargs(probe):
    """python-control ``kwargs_test.py`` style: the table must cover every exported wrapper."""
    import shields

    table = _wrapper_table(probe)
    exported = {
        obj
        for name in shields.__all__
        if isinstance(obj := getattr(shields, name), type) and issubclass(obj, gym.Wrapper | VectorWrapper)
    }
    assert exported == set(table), exported ^ set(table)
    for cls, make in table.items():
        if cls is VectorRecordSafetyStatistics and not GYMNASIUM_1:
            continue  # needs gymnasium 1.x (tested there)
        make()  # builds with defaults
        with pytest.raises(
            TypeError, match=rf"{cls.__name__} got unknown keyword arguments: \['not_an_option'\]"
        ):
            make(not_an_option=1)


@pytest.mark.parametrize("bad", [-1.0, np.nan, np.inf, "0.1"])
@pytest.mark.parametrize("name", ["margin", "intervention_tol", "intervention_penalty"])
def test_single_and_vector_shields_validate_the_same_arguments(probe, name, bad):
    with pytest.raises(ValueError, match=name):
        CBFShield(probe(), **{name: bad})
    with pytest.raises(ValueError, match=name):
        VectorCBFShield(_sync(probe), **{name: bad})


def test_single_and_vector_info_built_in_one_place(probe):
    single = CBFShield(probe(wall=0.3), record_time=False)
    vector = VectorCBFShield(_sync(probe, wall=0.3), record_time=False)
    single.reset(seed=0)
    vector.reset(seed=0)
    for _ in range(4):
        _, r1, _, _, info = single.step(np.array([1.0]))
        _, r2, _, _, infos = vector.step(np.ones((2, 1)))
    shield_keys = {k for k in info if k.startswith("shield_")}
    assert shield_keys == set(SHIELD_INFO_KEYS)
    assert {k for k in infos if k.startswith("shield_")} == shield_keys
    assert {k for k in infos if k.startswith("_shield_")} == {f"_{k}" for k in shield_keys}
    for key in SHIELD_INFO_KEYS:
        np.testing.assert_array_equal(np.asarray(infos[key])[0], np.asarray(info[key]), err_msg=key)
    assert info["shield_intervened"] and info["shield_solve_time_s"] == 0.0


def test_intervention_penalty_single_and_vector(probe):
    single = CBFShield(probe(wall=0.05), intervention_penalty=2.0)
    vector = VectorCBFShield(_sync(probe, wall=0.05), intervention_penalty=2.0)
    single.reset(seed=0)
    vector.reset(seed=0)
    _, r1, _, _, info = single.step(np.array([1.0]))
    _, r2, _, _, _ = vector.step(np.ones((2, 1)))
    assert info["shield_intervention"] == pytest.approx(0.9)  # u ≤ 2 h = 0.1
    assert r1 == pytest.approx(-1.8)
    np.testing.assert_allclose(r2, [-1.8, -1.8])


def test_subclass_hook_adjusts_rows(probe):
    class Capped(CBFShield):
        def adjust_constraints(self, A, b, x, p):
            return np.vstack([A, [[1.0]]]), np.append(b, 0.5)  # one extra row u ≤ 0.5

    env = Capped(probe(wall=100.0))
    env.reset(seed=0)
    u, info = env.filter_action(np.array([1.0]))
    assert u[0] == pytest.approx(0.5) and info["shield_intervened"]


# ------------------------------------------------------------------ statistics key
def _run_episode(env, steps=5):
    env.reset(seed=0)
    for k in range(steps):
        _, _, term, trunc, info = env.step(np.array([1.0]))
        if term or trunc:
            return k + 1, info
    raise AssertionError("the episode did not end")


@pytest.mark.parametrize("order", ["ours_inside", "ours_outside"])
def test_statistics_coexist_with_gymnasium_record_episode_statistics(probe, order):
    base = TimeLimit(CBFShield(probe()), max_episode_steps=4)
    if order == "ours_inside":
        env = RecordEpisodeStatistics(RecordSafetyStatistics(base))
    else:
        env = RecordSafetyStatistics(RecordEpisodeStatistics(base))
    length, info = _run_episode(env)
    assert length == 4
    assert info["episode"]["l"] == 4 and info["safety"]["l"] == 4
    assert info["safety"]["r"] == pytest.approx(float(np.ravel(info["episode"]["r"])[0]))
    assert info["safety"]["intervention_rate"] == 0.0 and info["safety"]["min_h"] == pytest.approx(0.6)


@requires_gymnasium_1
def test_vector_statistics_coexist_with_gymnasium_record_episode_statistics(probe):
    from gymnasium.wrappers.vector import RecordEpisodeStatistics as VectorRecordEpisodeStatistics

    venv = gym.vector.SyncVectorEnv([lambda: TimeLimit(probe(), 3) for _ in range(2)])
    for env in (
        VectorRecordEpisodeStatistics(VectorRecordSafetyStatistics(VectorCBFShield(venv))),
        VectorRecordSafetyStatistics(VectorRecordEpisodeStatistics(VectorCBFShield(venv))),
    ):
        env.reset(seed=0)
        for _ in range(3):
            _, _, _, _, infos = env.step(np.ones((2, 1)))
        np.testing.assert_array_equal(infos["_safety"], [True, True])
        np.testing.assert_array_equal(infos["safety"]["l"], infos["episode"]["l"])


@requires_gymnasium_1
def test_stats_key_is_honoured_and_never_overwrites(probe):
    assert DEFAULT_STATS_KEY == "safety"
    base = lambda: TimeLimit(CBFShield(probe()), max_episode_steps=2)  # noqa: E731
    _, info = _run_episode(RecordSafetyStatistics(base(), stats_key="shield_stats"))
    assert "shield_stats" in info and "safety" not in info and "episode" not in info
    # two statistics wrappers on one key: the outer one raises instead of overwriting
    with pytest.raises(ValueError, match="already holds 'safety'"):
        _run_episode(RecordSafetyStatistics(RecordSafetyStatistics(base())))
    # "episode" is allowed with a warning, and collides loudly with Gymnasium's wrapper
    with pytest.warns(UserWarning, match="RecordEpisodeStatistics"):
        ours = RecordSafetyStatistics(RecordEpisodeStatistics(base()), stats_key="episode")
    with pytest.raises(ValueError, match="already holds 'episode'"):
        _run_episode(ours)
    with pytest.warns(UserWarning, match="RecordEpisodeStatistics"):
        VectorRecordSafetyStatistics(_sync(probe), stats_key="episode")
    for bad in ("", None, 3):
        with pytest.raises(TypeError, match="stats_key"):
            RecordSafetyStatistics(probe(), stats_key=bad)


def test_min_h_is_nan_aware(probe):
    def nan_step(env, action):
        info = env._info()
        info.update(h=np.array([np.nan]), cost=np.nan, violation=True)
        return np.zeros(1), 0.0, False, True, info  # one NaN step ends the episode

    env = RecordSafetyStatistics(CBFShield(probe(step_fn=nan_step)))
    _, info = _run_episode(env)
    assert np.isnan(info["safety"]["min_h"]) and np.isnan(info["safety"]["max_penetration"])
    assert info["safety"]["violation_steps"] == 1 and info["safety"]["violated"]


def test_single_statistics_are_python_scalars(probe):

    _, info = _run_episode(RecordSafetyStatistics(TimeLimit(CBFShield(probe()), 3)))
    assert tuple(info["safety"]) == STATS_FIELDS
    assert all(type(v) in (bool, int, float) for v in info["safety"].values()), info["safety"]


def test_statistics_aggregate_a_scripted_episode(probe):
    """Every aggregate against hand-computed values (scripted infos, no shield, then one with)."""
    script = [  # h, cost, penetration, collision, success, reward
        ([0.5, 0.2], 0.0, 0.0, False, False, 1.0),
        ([-0.1, 0.3], 0.1, 0.02, True, False, -2.0),
        ([0.4, -0.3], 0.3, 0.0, False, True, 0.5),
    ]

    def scripted(env, action):
        h, cost, pen, coll, succ, r = script[len(env.received) - 1]
        info = {"h": np.array(h), "cost": cost, "violation": cost > 0, "penetration": pen}
        info |= {"collision": coll, "success": succ}
        return np.zeros(1), r, False, len(env.received) == len(script), info

    _, info = _run_episode(RecordSafetyStatistics(probe(step_fn=scripted)))
    ep = info["safety"]
    assert ep["r"] == pytest.approx(-0.5) and ep["l"] == 3 and ep["cost"] == pytest.approx(0.4)
    assert ep["violation_steps"] == 2 and ep["violated"]
    assert ep["min_h"] == -0.3 and ep["max_penetration"] == 0.02  # the env's penetration wins
    assert ep["collision"] and ep["success"]
    assert ep["intervention_rate"] == 0.0 and ep["relaxed_steps"] == 0 and ep["mean_solve_time_s"] == 0.0

    # shielded: u ≤ 2 h on ẋ = u, h = 0.25 − x, request 1 → every step cut to 2 h, h_{k+1} = 0.8 h_k
    env = RecordSafetyStatistics(TimeLimit(CBFShield(probe(wall=0.25)), 3))
    _, info = _run_episode(env)
    hs = 0.25 * 0.8 ** np.arange(4)
    ep = info["safety"]
    assert ep["intervention_rate"] == 1.0
    assert ep["mean_correction"] == pytest.approx(np.mean(1 - 2 * hs[:3]))
    assert ep["min_h"] == pytest.approx(hs[3]) and ep["max_penetration"] == 0.0
    assert ep["infeasible_steps"] == 0 and not ep["violated"] and ep["mean_solve_time_s"] > 0


@pytest.mark.parametrize("order", ["ours_inside", "ours_outside"])
def test_statistics_coexist_with_sb3_monitor(probe, order):
    monitor = pytest.importorskip("stable_baselines3.common.monitor")
    base = TimeLimit(CBFShield(probe()), max_episode_steps=4)
    if order == "ours_inside":
        env = monitor.Monitor(RecordSafetyStatistics(base))
    else:
        env = RecordSafetyStatistics(monitor.Monitor(base))
    _, info = _run_episode(env)
    assert info["episode"]["l"] == 4 and info["safety"]["l"] == 4


def test_solver_options_reach_the_backend_single_and_vector():
    pytest.importorskip("proxsuite")
    env = CBFShield(gym.make("safe_envs/ACC-v2"), solver="proxsuite", solver_options={"max_iter": 7})
    assert env.filter.backend.options["max_iter"] == 7
    venv = gym.vector.SyncVectorEnv([lambda: gym.make("safe_envs/ACC-v2")] * 2)
    vshield = VectorCBFShield(venv, solver="daqp", solver_options={})
    assert vshield.core.qp.solver_name == "daqp"
    with pytest.raises(TypeError, match="unknown option"):
        CBFShield(gym.make("safe_envs/ACC-v2"), solver="proxsuite", solver_options={"bogus": 1})
