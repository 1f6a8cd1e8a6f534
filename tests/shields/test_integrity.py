"""Shield integrity: corrupt state data, NaN barrier bookkeeping, wrapped action spaces, strict
settings, pickling of every env (shielded and vector-shielded) and threads.

Each test reproduces a way a shield could let an unsafe action through silently and checks that it
now fails loudly (a clear error) or safely (the declared fallback, labelled ``invalid_input``).
"""

from __future__ import annotations

import copy
import functools
import pickle
import threading
import warnings

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import ClipAction, RescaleAction, TransformObservation

import safe_envs
from shields import CBFShield, MitigatedCBFShield, RecordSafetyStatistics, VectorCBFShield
from shields.core import InvalidStateError
from shields.inputs import all_finite
from shields.mitigations import DisturbanceObserver
from shields.statistics import SafetyStatistics
from tests.safe_envs.fast_kwargs import FAST_KWARGS

#: ways to corrupt what the shield reads: (key, how); "drop" removes the key
CORRUPTIONS = [
    ("state_estimate", np.nan),
    ("state_estimate", np.inf),
    ("state_estimate", -np.inf),
    ("state_estimate", None),
    ("state_estimate", "drop"),
    ("state_estimate", "short"),
    ("state_estimate", "complex"),
    ("safety_params", np.nan),
    ("safety_params", None),
    ("safety_params", "drop"),
]
#: a sub-env's short or complex estimate already fails in Gymnasium's merge of the sub-env infos
VECTOR_CORRUPTIONS = [c for c in CORRUPTIONS if not isinstance(c[1], str) or c[1] == "drop"]


def corrupt(info: dict, key: str, how) -> dict:
    """A copy of ``info`` with ``key`` corrupted as ``how`` says (first entry, or the whole value)."""
    info = dict(info)
    if how == "drop":
        info.pop(key, None)
    elif how is None:
        info[key] = None
    elif how == "short":
        info[key] = np.asarray(info[key])[:-1]
    elif how == "complex":
        info[key] = np.asarray(info[key]) + 0j
    elif how == "entry_none":  # one entry None: an object array
        value = np.array(info[key], dtype=object)
        value[0] = None
        info[key] = value
    else:
        value = np.array(info[key], dtype=float)
        value.reshape(-1)[0] = how
        info[key] = value
    return info


class CorruptInfo(gym.Wrapper):
    """Corrupts ``key`` of every info from step ``start`` on (between the env and the shield)."""

    def __init__(self, env, key, how, start=0):
        super().__init__(env)
        self.key, self.how, self.start, self.t = key, how, start, 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.t = 0
        return obs, (corrupt(info, self.key, self.how) if self.start == 0 else info)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        self.t += 1
        return obs, r, term, trunc, (corrupt(info, self.key, self.how) if self.t >= self.start else info)


# ------------------------------------------------------------------ corrupt state data
@pytest.mark.parametrize(("key", "how"), CORRUPTIONS)
def test_corrupt_info_raises_naming_key_env_and_value(key, how):
    env = CBFShield(CorruptInfo(gym.make("safe_envs/ACC-v2"), key, how))
    env.reset(seed=0)
    with pytest.raises(InvalidStateError, match=rf"safe_envs/ACC-v2.*{key}") as err:
        env.step(env.action_space.high)
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize(("key", "how"), CORRUPTIONS)
def test_corrupt_info_fallback_is_labelled_and_counted(key, how):
    brake = np.array([-1.0], dtype=np.float32)
    env = RecordSafetyStatistics(
        CBFShield(
            CorruptInfo(gym.make("safe_envs/ACC-v2", duration_s=2.0), key, how, start=10),
            on_invalid_state="fallback",
            fallback_action=brake,
        )
    )
    env.reset(seed=0)
    statuses, applied = [], []
    with pytest.warns(RuntimeWarning, match="fallback"):
        done = False
        while not done:
            _, _, term, trunc, info = env.step(env.action_space.high)
            statuses.append(info["shield_status"])
            applied.append(info["shield_applied"][0])
            done = term or trunc
    # the info of step 10 is the first corrupt one: step 11 is the first the shield cannot filter
    assert set(statuses[:10]) <= {"optimal", "relaxed"}
    assert set(statuses[10:]) == {"invalid_input"}
    assert applied[10:] == [-1.0] * (len(statuses) - 10)
    assert info["safety"]["invalid_input_steps"] == len(statuses) - 10
    assert info["safety"]["solver_error_steps"] == 0


def test_last_certified_fallback_by_name():
    env = CBFShield(
        CorruptInfo(gym.make("safe_envs/ACC-v2"), "state_estimate", np.nan, start=5),
        on_invalid_state="fallback",
        fallback_action="last_certified",
    )
    env.reset(seed=0)
    for _ in range(5):
        _, _, _, _, info = env.step(np.array([0.25], dtype=np.float32))
        assert info["shield_status"] == "optimal"
    certified = info["shield_applied"].copy()
    with pytest.warns(RuntimeWarning):
        _, _, _, _, info = env.step(env.action_space.high)
    assert info["shield_status"] == "invalid_input"
    np.testing.assert_array_equal(info["shield_applied"], certified)
    assert np.isnan(info["shield_h"]).all()


def test_callable_fallback_gets_last_info_and_is_clipped():
    seen = []

    def backup(info):
        seen.append(info)
        return np.array([-7.0])

    env = CBFShield(
        CorruptInfo(gym.make("safe_envs/ACC-v2"), "safety_params", "drop"),
        on_invalid_state="fallback",
        fallback_action=backup,
    )
    _, info0 = env.reset(seed=0)
    with pytest.warns(RuntimeWarning):
        _, _, _, _, info = env.step(env.action_space.high)
    assert seen[0] is env.last_info or "safety_params" not in seen[0]
    assert info["shield_applied"][0] == -1.0  # clipped to the box


def test_bad_fallback_arguments_raise():
    env = gym.make("safe_envs/ACC-v2")
    with pytest.raises(ValueError, match="on_invalid_state"):
        CBFShield(env, on_invalid_state="ignore")
    with pytest.raises(ValueError, match="fallback_action"):
        CBFShield(env, on_invalid_state="fallback", fallback_action=[np.nan])
    shield = CBFShield(
        CorruptInfo(env, "state_estimate", None), on_invalid_state="fallback", fallback_action=lambda i: "x"
    )
    shield.reset(seed=0)
    with pytest.raises(ValueError, match="fallback_action"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        shield.step(shield.action_space.high)


def test_full_throttle_with_nan_estimate_never_passes_as_optimal():
    """The reported case: NaN estimate at full throttle went through as ``optimal`` (collision)."""
    env = RecordSafetyStatistics(
        CBFShield(
            CorruptInfo(gym.make("safe_envs/ACC-v2", duration_s=20.0), "state_estimate", np.nan),
            on_invalid_state="fallback",
            fallback_action=np.array([-1.0]),
        )
    )
    env.reset(seed=0)
    done = False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        while not done:
            _, _, term, trunc, info = env.step(env.action_space.high)
            assert info["shield_status"] == "invalid_input"
            done = term or trunc
    assert not info["safety"]["collision"]


def test_mitigated_shield_validates_and_keeps_its_state_clean():
    env = MitigatedCBFShield(
        CorruptInfo(gym.make("safe_envs/QuadrotorVIO-v2", duration_s=1.0), "state_estimate", np.nan, start=3),
        [DisturbanceObserver()],
        on_invalid_state="fallback",
    )
    _, info = env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for _ in range(6):
            _, _, _, _, info = env.step(info["nominal_action"])
    assert info["shield_status"] == "invalid_input"
    assert np.all(np.isfinite(env.mitigations.dhat)) and np.all(np.isfinite(env.mitigations.x_shield))
    with pytest.raises(InvalidStateError):
        bad = MitigatedCBFShield(CorruptInfo(gym.make("safe_envs/QuadrotorVIO-v2"), "state_estimate", None))
        bad.reset(seed=0)
        bad.step(np.zeros(2, dtype=np.float32))


def _vector(n=3, corrupt_env=1, key="state_estimate", how=np.nan, **shield_kwargs):
    def make(i):
        def thunk():
            env = gym.make("safe_envs/ACC-v2")
            return CorruptInfo(env, key, how) if i == corrupt_env else env

        return thunk

    return VectorCBFShield(gym.vector.SyncVectorEnv([make(i) for i in range(n)]), **shield_kwargs)


@pytest.mark.parametrize(("key", "how"), VECTOR_CORRUPTIONS)
def test_vector_shield_raises_naming_the_sub_env(key, how):
    venv = _vector(key=key, how=how)
    venv.reset(seed=0)
    with pytest.raises(InvalidStateError, match=rf"sub-env 1: .*{key}"):
        venv.step(np.ones((3, 1), dtype=np.float32))


@pytest.mark.parametrize(("key", "how"), VECTOR_CORRUPTIONS)
def test_vector_shield_fallback_only_on_invalid_sub_envs(key, how):
    ref = _vector(corrupt_env=-1)
    venv = _vector(key=key, how=how, on_invalid_state="fallback", fallback_action=np.array([-1.0]))
    ref.reset(seed=0)
    venv.reset(seed=0)
    req = np.ones((3, 1), dtype=np.float32)
    with pytest.warns(RuntimeWarning):
        _, _, _, _, info = venv.step(req)
    _, _, _, _, ref_info = ref.step(req)
    assert info["shield_status"].tolist() == ["optimal", "invalid_input", "optimal"]
    assert info["shield_applied"][1, 0] == -1.0
    for k in ("shield_applied", "shield_h", "shield_slack", "shield_intervention"):
        np.testing.assert_array_equal(info[k][[0, 2]], ref_info[k][[0, 2]])
    assert np.isnan(info["shield_h"][1]).all()


@pytest.mark.parametrize("corrupt_env", [0, 1, 2])
def test_one_bad_entry_in_one_sub_env_condemns_only_that_sub_env(corrupt_env):
    """A ``None`` in one sub-env's estimate makes Gymnasium's merged stack ``object`` when that sub-env
    comes first: the other sub-envs' rows are still real numbers and are filtered as usual."""
    ref = _vector(corrupt_env=-1)
    venv = _vector(
        corrupt_env=corrupt_env,
        how="entry_none",
        on_invalid_state="fallback",
        fallback_action=np.array([-1.0]),
    )
    ref.reset(seed=0)
    venv.reset(seed=0)
    req = np.ones((3, 1), dtype=np.float32)
    with pytest.warns(RuntimeWarning, match="sub-env"):
        _, _, _, _, info = venv.step(req)
    _, _, _, _, ref_info = ref.step(req)
    expected = ["optimal"] * 3
    expected[corrupt_env] = "invalid_input"
    assert info["shield_status"].tolist() == expected
    good = [i for i in range(3) if i != corrupt_env]
    for k in ("shield_applied", "shield_h", "shield_slack", "shield_intervention"):
        np.testing.assert_array_equal(info[k][good], ref_info[k][good])


def test_vector_last_certified_fallback_per_sub_env():
    venv = _vector(n=2, corrupt_env=-1, on_invalid_state="fallback", fallback_action="last_certified")
    venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.array([[0.1], [0.2]], dtype=np.float32))
    assert info["shield_status"].tolist() == ["optimal", "optimal"]
    venv._infos = dict(venv._infos, state_estimate=np.full((2, 3), np.nan))
    with pytest.warns(RuntimeWarning):
        u, sinfo = venv.filter_actions(np.ones((2, 1)))
    np.testing.assert_array_equal(u, info["shield_applied"])
    assert sinfo["shield_status"].tolist() == ["invalid_input"] * 2


def test_vector_shield_validates_intervention_tol():
    venv = gym.vector.SyncVectorEnv([lambda: gym.make("safe_envs/ACC-v2")])
    for bad in (-1.0, np.nan, np.inf, "0.1", True):
        with pytest.raises(ValueError, match="intervention_tol"):
            VectorCBFShield(venv, intervention_tol=bad)


# ------------------------------------------------------------------ NaN barrier bookkeeping
def test_nan_barrier_value_is_a_violation_and_propagates():
    stats = SafetyStatistics(1)
    stats.start()
    stats.observe_step(0.0, {"h": np.array([1.0, 2.0]), "cost": 0.0, "violation": False})
    stats.observe_step(0.0, {"h": np.array([np.nan, 2.0]), "cost": 0.0, "violation": False})
    stats.observe_step(0.0, {"h": np.array([3.0, 2.0]), "cost": 0.0, "violation": False})
    s = stats.summary()
    assert s["violation_steps"][0] == 1 and s["violated"][0]
    assert np.isnan(s["min_h"][0])


def test_nan_barrier_value_in_one_of_many_episodes():
    stats = SafetyStatistics(3)
    stats.start()
    h = np.array([[1.0], [np.inf], [np.nan]])
    stats.observe_step(np.zeros(3), {"h": h, "cost": np.zeros(3), "violation": np.zeros(3, bool)})
    s = stats.summary()
    assert s["violation_steps"].tolist() == [0, 1, 1]
    assert s["min_h"][0] == 1.0 and np.isnan(s["min_h"][2])


# ------------------------------------------------------------------ wrapped action spaces
@pytest.mark.parametrize("inner", [lambda e: RescaleAction(e, -2.0, 2.0), ClipAction])
def test_action_wrapper_below_the_shield_raises(inner):
    with pytest.raises(ValueError, match="directly on the env"):
        CBFShield(inner(gym.make("safe_envs/ACC-v2")))
    with pytest.raises(ValueError, match="directly on the env"):
        VectorCBFShield(gym.vector.SyncVectorEnv([lambda: inner(gym.make("safe_envs/ACC-v2"))]))


def test_changed_action_space_below_the_shield_raises():
    env = gym.make("safe_envs/ACC-v2")
    wrapped = gym.Wrapper(env)
    wrapped.action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
    with pytest.raises(ValueError, match="differs"):
        CBFShield(wrapped)


def test_rescaling_outside_and_observation_wrappers_inside_are_allowed():
    env = gym.make("safe_envs/ACC-v2", duration_s=5.0)
    obs_wrapped = TransformObservation(env, lambda o: 2 * o, env.observation_space)
    outside = RecordSafetyStatistics(RescaleAction(CBFShield(obs_wrapped), -2.0, 2.0))
    outside.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, info = outside.step(np.array([2.0], dtype=np.float32))
        done = term or trunc
    assert not info["safety"]["violated"]
    assert CBFShield(CBFShield(gym.make("safe_envs/ACC-v2"))).action_space.shape == (1,)


# ------------------------------------------------------------------ pickling
ROUND_TRIPS = {
    "pickle": lambda obj: pickle.loads(pickle.dumps(obj)),
    "cloudpickle": lambda obj: cloudpickle.loads(cloudpickle.dumps(obj)),
    "deepcopy": copy.deepcopy,
}


def _continue(env, action, steps=3):
    out = []
    for _ in range(steps):
        obs, reward, term, trunc, info = env.step(action)
        out.append((np.asarray(obs), float(np.sum(reward)), np.asarray(info["h"])))
    return out


def _same(a, b):
    for (oa, ra, ha), (ob, rb, hb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb
        np.testing.assert_array_equal(ha, hb)


@pytest.mark.parametrize("how", sorted(ROUND_TRIPS))
@pytest.mark.parametrize("env_id", sorted(safe_envs.ENV_IDS))
@pytest.mark.parametrize("shield", ["none", "cbf", "vector"])
def test_round_trip_continues_identically(env_id, how, shield):
    kwargs = FAST_KWARGS[env_id]
    if shield == "vector":
        make = functools.partial(gym.make, env_id, **kwargs)  # picklable, unlike a local lambda
        env = VectorCBFShield(gym.vector.SyncVectorEnv([make] * 2))
        action = np.stack([env.single_action_space.high] * 2)
    else:
        env = gym.make(env_id, **kwargs)
        env = CBFShield(env) if shield == "cbf" else env
        action = env.action_space.high
    env.reset(seed=3)
    env.step(action)
    copied = ROUND_TRIPS[how](env)
    _same(_continue(copied, action), _continue(env, action))


# ------------------------------------------------------------------ threads
def _acc_trajectory(steps: int, seed: int) -> np.ndarray:
    env = CBFShield(gym.make("safe_envs/ACC-v2", duration_s=1e4), record_time=False)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = np.empty((steps, 3))
    for k in range(steps):
        _, _, _, _, info = env.step(rng.uniform(-1.0, 1.0, 1).astype(np.float32) * 2)
        out[k] = info["shield_applied"][0], info["h"].min(), info["shield_status"] == "optimal"
    return out


def test_threads_give_the_single_threaded_trajectories():
    steps, seeds = 2000, [0, 1, 2, 3]
    expected = {s: _acc_trajectory(steps, s) for s in seeds}
    got: dict[int, np.ndarray] = {}

    def work(seed):
        got[seed] = _acc_trajectory(steps, seed)

    threads = [threading.Thread(target=work, args=(s,)) for s in seeds]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for s in seeds:
        np.testing.assert_array_equal(got[s], expected[s])


# ------------------------------------------------------------------ the finiteness test itself
@pytest.mark.parametrize(
    ("value", "expected"),
    [
        (np.array([1e308, 1e308]), True),  # the sum overflows: the element-wise test decides
        (np.full(100, 1e308), True),
        (np.array([1.0, np.nan]), False),
        (np.r_[np.ones(99), -np.inf], False),
        (np.full((8, 3), np.nan), False),
        (np.array([2**62, 2**62], dtype=np.int64), True),
        (np.zeros(3, dtype=np.float32), True),
    ],
)
def test_all_finite(value, expected):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # NumPy's overflow warning of the sum
        assert all_finite(value) is expected
