"""CBFShield, VectorCBFShield and RecordSafetyStatistics on a probe env and on ACC-v0."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from shields import (
    Barrier,
    CBFShield,
    ControlAffineModel,
    RecordSafetyStatistics,
    SafetyModel,
    VectorCBFShield,
)

_PROBE_MODEL = None


def probe_model():
    global _PROBE_MODEL
    if _PROBE_MODEL is None:
        model = ControlAffineModel(
            "probe", 1, 1, f=lambda x, p: [0], g=lambda x, p: [[1]], u_low=[-1], u_high=[1], param_dim=1
        )
        _PROBE_MODEL = SafetyModel(model, [Barrier("wall", lambda x, p: p[0] - x[0], [2.0], "cbf")], "probe")
    return _PROBE_MODEL


class ProbeEnv(gym.Env):
    """ẋ = u on a line, wall at p; the test injects the step function (Gymnasium testing_env style)."""

    def __init__(self, step_fn=None, wall=1.0):
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float64)
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (1,), np.float64)
        self.safety_model = probe_model()
        self.wall = wall
        self.x = 0.0
        self.step_fn = step_fn
        self.received = []

    def _info(self):
        h = self.wall - self.x
        return {
            "state_estimate": np.array([self.x]),
            "safety_params": np.array([self.wall]),
            "h": np.array([h]),
            "cost": float(h < 0),
            "violation": h < 0,
            "success": False,
            "nominal_action": np.array([1.0]),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0.0
        return np.array([self.x]), self._info()

    def step(self, action):
        self.received.append(np.array(action, copy=True))
        if self.step_fn is not None:
            return self.step_fn(self, action)
        self.x += 0.1 * float(action[0])
        return np.array([self.x]), 0.0, False, False, self._info()


def test_shield_filters_and_reports():
    env = CBFShield(ProbeEnv())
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


def test_shield_out_of_box_request_is_projected():
    env = CBFShield(ProbeEnv(wall=100.0))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([5.0]))
    assert info["shield_applied"][0] == pytest.approx(1.0)
    assert info["shield_intervened"]


@pytest.mark.parametrize("bad", [np.array([np.nan]), np.array([np.inf]), np.zeros(3), "x"])
def test_shield_rejects_bad_actions(bad):
    env = CBFShield(ProbeEnv())
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(bad)


def test_shield_argument_errors():
    with pytest.raises(TypeError, match="unknown keyword"):
        CBFShield(ProbeEnv(), alpha=3)
    with pytest.raises(ValueError, match="unknown solver"):
        CBFShield(ProbeEnv(), solver="nope")
    with pytest.raises(ValueError, match="margin"):
        CBFShield(ProbeEnv(), margin=-1.0)

    class NoModel(ProbeEnv):
        def __init__(self):
            super().__init__()
            self.safety_model = None

    with pytest.raises(TypeError, match="safety model"):
        CBFShield(NoModel())
    with pytest.raises(gym.error.ResetNeeded):
        CBFShield(ProbeEnv()).step(np.array([0.0]))


def test_infeasible_constraint_reports_relaxed():
    env = CBFShield(ProbeEnv(wall=-5.0))  # already deep in the wall: u ≤ 2 h = -10 is impossible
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
    env = RecordSafetyStatistics(CBFShield(gym.make("safe_envs/ACC-v0", randomize_start=True)))
    for seed in range(12):
        min_h, info = _episode_min_h(env, policy, seed)
        assert min_h >= -1e-6, (policy, seed, min_h)
        assert info["episode"]["infeasible_steps"] == 0
        assert not info["episode"]["violated"]


def test_unshielded_max_violates():
    env = gym.make("safe_envs/ACC-v0", randomize_start=True)
    for seed in range(3):
        min_h, _ = _episode_min_h(env, "max", seed)
        assert min_h < -1.0


def test_statistics_episode_keys():
    env = RecordSafetyStatistics(CBFShield(gym.make("safe_envs/ACC-v0", duration_s=2.0)))
    _, info = env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(info["nominal_action"])
        done = term or trunc
    ep = info["episode"]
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
    make = lambda: gym.make("safe_envs/ACC-v0", randomize_start=True)  # noqa: E731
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

    sm = gym.make("safe_envs/ACC-v0").unwrapped.safety_model
    sm2 = pickle.loads(pickle.dumps(sm))
    x, p = np.array([0.0, 22.0, 40.0]), np.array([14.0])
    c1, c2 = sm.constraints(x, p), sm2.constraints(x, p)
    np.testing.assert_array_equal(c1.A, c2.A)
    np.testing.assert_array_equal(c1.b, c2.b)
    assert sm2.relative_degrees == sm.relative_degrees
    np.testing.assert_array_equal(sm2.lie_derivatives(0, x, p)[0], sm.lie_derivatives(0, x, p)[0])

    make = lambda: gym.make("safe_envs/ACC-v0", randomize_start=True)  # noqa: E731
    venv = VectorCBFShield(gym.vector.AsyncVectorEnv([make, make]))
    try:
        venv.reset(seed=[0, 1])
        for _ in range(200):
            _, _, _, _, infos = venv.step(np.ones((2, 1), np.float32))
            assert np.all(infos["h"] >= -1e-6)
    finally:
        venv.close()


def test_vector_statistics_match_single_env_statistics():
    from shields import VectorRecordSafetyStatistics

    n, kwargs = 3, {"randomize_start": True, "duration_s": 1.0}
    make = lambda: gym.make("safe_envs/ACC-v0", **kwargs)  # noqa: E731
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
                finished[i].append(info["episode"])
                pending[i] = True
        if "episode" in infos:
            for i in np.flatnonzero(infos["_episode"]):
                vec_eps[i].append({k: v[i] if np.ndim(v) else v for k, v in infos["episode"].items()})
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
                "success",
                "intervention_rate",
                "mean_correction",
                "relaxed_steps",
                "infeasible_steps",
            ):
                assert ve[key] == pytest.approx(se[key], rel=1e-5, abs=1e-6), (i, key)


@pytest.mark.parametrize("env_id", ["safe_envs/ACC-v0", "safe_envs/TractorTrailerTurn-v0"])
def test_shielded_env_passes_env_checkers(env_id):
    """A user may check the wrapped env; with record_time=False its info is deterministic."""
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "different from the unwrapped version" is expected here
        check_env(CBFShield(gym.make(env_id), record_time=False), skip_render_check=True)
