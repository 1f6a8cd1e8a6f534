"""Reference policies: in the action space, of its dtype, seeded, and the registry's errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import safe_envs
from safe_envs.evaluation.policies import (
    DEFAULT_POLICIES,
    NEEDS_ENV,
    NEEDS_MODEL,
    NEEDS_SHIELD,
    POLICIES,
    POLICY_SETS,
    expand_policies,
    make_policy,
)
from shields import CBFShield

SPACES = [
    spaces.Box(-1.0, 1.0, (1,), np.float32),
    spaces.Box(np.array([-2.5, -1.5, -0.5]), np.array([2.5, 1.5, 0.5]), dtype=np.float64),
    spaces.Box(0.5, 3.0, (2,), np.float32),  # zero lies outside: the zero policy clips
]


@pytest.mark.parametrize("space", SPACES, ids=["acc", "ttr", "positive"])
@pytest.mark.parametrize("name", sorted(set(POLICIES) - NEEDS_MODEL - NEEDS_SHIELD - NEEDS_ENV))
def test_every_policy_acts_inside_the_space(name, space):
    policy = make_policy(name, space, seed=3)
    info = {"nominal_action": space.low + 0.25 * (space.high - space.low)}
    for _ in range(20):
        a = policy(None, info)
        assert a.shape == space.shape and a.dtype == space.dtype
        assert space.contains(a), (name, a)


def test_constant_policies_are_the_bounds_and_the_clipped_zero():
    space = SPACES[2]
    assert np.array_equal(make_policy("max", space)(None, {}), space.high)
    assert np.array_equal(make_policy("min", space)(None, {}), space.low)
    assert np.array_equal(make_policy("zero", space)(None, {}), [0.5, 0.5])
    assert np.array_equal(make_policy("zero", SPACES[1])(None, {}), np.zeros(3))
    a = make_policy("max", space)
    a(None, {})[0] = 99.0  # callers may edit the returned array
    assert a(None, {})[0] == 3.0


def test_nominal_policy_returns_the_env_controller():
    space = SPACES[0]
    nominal = np.array([0.3], np.float32)
    out = make_policy("nominal", space)(None, {"nominal_action": nominal})
    np.testing.assert_array_equal(out, nominal)
    assert make_policy("nominal", space)(None, {"nominal_action": [0.3]}).dtype == np.float32
    with pytest.raises(KeyError, match="nominal_action"):
        make_policy("nominal", space)(None, {})


def test_random_policy_is_seeded_and_independent_of_the_env_rng():
    space = SPACES[1]
    policy = make_policy("random", space)
    policy.reset(seed=7)
    first = [policy(None, {}) for _ in range(5)]
    space.seed(123)
    space.sample()  # the env's own space RNG does not matter
    policy.reset(seed=7)
    again = [policy(None, {}) for _ in range(5)]
    np.testing.assert_array_equal(first, again)
    policy.reset(seed=8)
    assert not np.array_equal(first[0], policy(None, {}))
    # the same draws as the space itself seeded alike (the earlier evaluate script's convention)
    twin = spaces.Box(space.low, space.high, dtype=space.dtype, seed=7)
    np.testing.assert_array_equal(first[0], twin.sample())


def test_registry_errors_name_the_problem():
    assert set(DEFAULT_POLICIES) <= set(POLICIES) and "min" in POLICIES
    with pytest.raises(ValueError, match="unknown policy 'fast'"):
        make_policy("fast", SPACES[0])
    with pytest.raises(TypeError, match="Box"):
        make_policy("max", spaces.Discrete(3))
    with pytest.raises(ValueError, match="finite action bounds"):
        make_policy("random", spaces.Box(-np.inf, np.inf, (1,)))


def test_policies_run_on_every_registered_env():
    for env_id in safe_envs.ENV_IDS:
        if "Highway" in env_id:
            continue  # needs highway-env; covered by the suite script's smoke test
        env = CBFShield(gym.make(env_id))  # the attackers (NEEDS_SHIELD) search through it
        obs, info = env.reset(seed=0)
        for name in sorted(set(POLICIES) - NEEDS_ENV):  # rl_attack would train: test_rl_attacker.py
            policy = make_policy(name, env.action_space, 0, safety_model=env.unwrapped.safety_model, env=env)
            assert env.action_space.contains(policy(obs, info)), (
                env_id,
                name,
            )
        env.close()


def test_bangbang_holds_box_vertices_and_is_seeded():
    space = spaces.Box(-1.0, 2.0, (2,), np.float32)
    policy = make_policy("bangbang", space, seed=4)
    actions = np.array([policy(None, {}) for _ in range(300)])
    assert set(np.unique(actions)) <= {-1.0, 2.0}
    changes = int(np.sum(np.any(np.diff(actions, axis=0) != 0, axis=1)))
    assert 3 <= changes < 299  # held for several steps, but not forever
    again = make_policy("bangbang", space, seed=4)
    np.testing.assert_array_equal(actions, [again(None, {}) for _ in range(300)])


def test_adversary_pushes_the_most_critical_barrier_at_its_boundary():
    """ACC: both barriers decrease with throttle (A = [+, +]): the adversary always picks full throttle;
    the vertex it picks minimises the most critical row's highest-order term over all vertices."""
    env = gym.make("safe_envs/ACC-v2")
    model = env.unwrapped.safety_model
    policy = make_policy("adversary", env.action_space, safety_model=model)
    _, info = env.reset(seed=0)
    a = policy(None, info)
    np.testing.assert_array_equal(a, env.action_space.high)
    env = gym.make("safe_envs/TractorTrailerTurn-v2")
    model = env.unwrapped.safety_model
    policy = make_policy("adversary", env.action_space, safety_model=model)
    _, info = env.reset(seed=0)
    rows = model.constraints(info["state_estimate"], info["safety_params"])
    i = int(np.argmin(rows.h))
    lo, hi = env.action_space.low, env.action_space.high
    vertices = np.array(np.meshgrid(*zip(lo, hi))).reshape(len(lo), -1).T
    best = max(float(rows.A[i] @ v) for v in vertices)
    assert float(rows.A[i] @ policy(None, info)) == pytest.approx(best)
    with pytest.raises(ValueError, match="safety model"):
        make_policy("adversary", env.action_space)


def test_policy_sets_expand_in_order_without_repeats():
    assert expand_policies(["any"]) == ("random", "max", "min", "bangbang", "adversary")
    assert expand_policies(["max", "any", "nominal"]) == (
        "max",
        "random",
        "min",
        "bangbang",
        "adversary",
        "nominal",
    )
    assert expand_policies(["all"]) == tuple(POLICIES) and expand_policies([]) == ()
    assert not set(POLICY_SETS) & set(POLICIES)  # a set name never shadows a policy
    assert all(set(members) <= set(POLICIES) for members in POLICY_SETS.values())
    with pytest.raises(ValueError, match=r"unknown policies \['anything'\].*sets \['any', 'attack', 'all'\]"):
        expand_policies(["any", "anything"])
    with pytest.raises(TypeError, match="string 'any'"):
        expand_policies("any")
