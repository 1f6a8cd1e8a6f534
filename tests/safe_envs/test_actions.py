"""Out-of-box actions: clipped to the box and flagged (``info["action_clipped"]``) by default, as
Gymnasium's continuous envs clip; refused with ``strict_actions=True``; NaN, inf and wrong shapes always
refused. Single envs, the batched envs (per sub-env, equal to the single envs) and the shielded twins."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs
from safe_envs.core import clip_action
from safe_envs.core.validation import ActionCheck, action_tolerance
from tests.compat import skip_without_extras
from tests.safe_envs.fast_kwargs import FAST_KWARGS
from tests.safe_envs.vector_compare import make_pair, same_step

ENV_IDS = sorted(safe_envs.ENV_IDS)
BATCHED_IDS = sorted(k for k, v in safe_envs.ENV_IDS.items() if "vector_entry_point" in v)
SPACE = gym.spaces.Box(np.array([-1.0, 0.0]), np.array([1.0, 3.0]), dtype=np.float64)


def make(env_id: str, **kwargs) -> gym.Env:
    skip_without_extras(env_id)
    return gym.make(env_id, **{**FAST_KWARGS.get(env_id, {}), **kwargs})


def _far_outside(space: gym.spaces.Box) -> np.ndarray:
    """An action well outside the box in every entry: above it in the first, below it in the others."""
    lo, hi = space.low.astype(np.float64), space.high.astype(np.float64)
    a = lo - 0.5 * (hi - lo) - 1.0
    a[0] = hi[0] + 0.5 * (hi[0] - lo[0]) + 1.0
    return a


def test_clip_action_clips_to_the_box_and_flags_only_beyond_the_tolerance():
    a, clipped = clip_action(SPACE, [1.5, -2.0])
    np.testing.assert_array_equal(a, [1.0, 0.0], strict=True)  # float64, exactly the bounds
    assert clipped is True
    a, clipped = clip_action(SPACE, np.array([0.25, 3.0], np.float32))
    np.testing.assert_array_equal(a, [0.25, 3.0])
    assert clipped is False
    tol = action_tolerance(SPACE)  # 1e-6 · max(1, high − low): [2e-6, 3e-6]
    np.testing.assert_array_equal(tol, [2e-6, 3e-6])
    a, clipped = clip_action(SPACE, [1.0 + 0.5 * tol[0], 0.0])  # rounding: clipped silently
    assert a[0] == 1.0 and clipped is False
    a, clipped = clip_action(SPACE, [1.0 + 2 * tol[0], 0.0])
    assert a[0] == 1.0 and clipped is True


def test_strict_refuses_out_of_box_and_every_mode_refuses_non_finite_and_wrong_shapes():
    with pytest.raises(ValueError, match=r"outside the action space .* strict_actions=True"):
        clip_action(SPACE, [1.5, 0.0], strict=True)
    for strict in (False, True):
        for bad in ([np.nan, 0.0], [0.0, np.inf], [-np.inf, 0.0]):
            with pytest.raises(ValueError, match="finite"):
                clip_action(SPACE, bad, strict=strict)
        with pytest.raises(ValueError, match="shape"):
            clip_action(SPACE, [0.0, 0.0, 0.0], strict=strict)
        with pytest.raises(TypeError, match="numeric"):
            clip_action(SPACE, [True, False], strict=strict)


@pytest.mark.parametrize("strict", [False, True])
def test_action_check_clip_equals_clip_action(strict):
    """The precomputed fast path gives clip_action's array, flag and error, bit for bit."""
    check, rng = ActionCheck(SPACE, strict=strict), np.random.default_rng(0)
    lo, hi = SPACE.low, SPACE.high
    actions = [lo, hi, lo - 1e-7, hi + 1e-7, hi + 1e-3, lo - 1.0, np.array([np.nan, 0.0])]
    actions += [rng.uniform(lo - 0.5, hi + 0.5) for _ in range(50)]
    for raw in actions:
        for action in (raw, raw.astype(np.float32)):
            try:
                expected = clip_action(SPACE, action, strict=strict)
            except ValueError as exc:
                with pytest.raises(ValueError) as got:
                    check.clip(action)
                assert str(got.value) == str(exc)
                continue
            got = check.clip(action)
            np.testing.assert_array_equal(got[0], expected[0], strict=True)
            assert got[1] is expected[1]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_out_of_box_action_steps_as_the_clipped_action_and_is_flagged(env_id):
    """The far-outside action gives exactly the step of the clipped one; only the flag differs."""
    a_env, b_env = make(env_id), make(env_id)
    (oa, ia), (ob, ib) = a_env.reset(seed=5), b_env.reset(seed=5)
    assert ia["action_clipped"] is False and ib["action_clipped"] is False
    space = a_env.action_space
    far = _far_outside(space)
    inside = np.clip(far, space.low, space.high)
    oa, ra, ta, ua, ia = a_env.step(far)
    ob, rb, tb, ub, ib = b_env.step(inside)
    assert ia["action_clipped"] is True and ib["action_clipped"] is False
    np.testing.assert_array_equal(oa, ob)
    assert (ra, ta, ua) == (rb, tb, ub)
    np.testing.assert_array_equal(ia["h"], ib["h"])
    np.testing.assert_array_equal(ia["state_estimate"], ib["state_estimate"])
    a_env.close()
    b_env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_strict_actions_keeps_the_error(env_id):
    env = make(env_id, strict_actions=True)
    env.reset(seed=0)
    assert env.unwrapped.strict_actions is True
    with pytest.raises(ValueError, match="outside the action space"):
        env.step(_far_outside(env.action_space))
    _, _, _, _, info = env.step(np.asarray(info_nominal(env), np.float64))
    assert info["action_clipped"] is False
    env.close()
    with pytest.raises(TypeError, match="strict_actions"):
        make(env_id, strict_actions="yes")


def info_nominal(env: gym.Env) -> np.ndarray:
    """A mid-box action."""
    space = env.action_space
    return (space.low.astype(np.float64) + space.high.astype(np.float64)) / 2


@pytest.mark.parametrize("env_id", BATCHED_IDS)
def test_batched_env_clips_per_sub_env_as_the_single_envs(env_id):
    """Sub-envs 0 and 2 send out-of-box actions, sub-env 1 an inside one: the batched env equals N single
    envs in a SyncVectorEnv (1e-12), flags included, over steps with autoresets."""
    skip_without_extras(env_id)
    native, sync = make_pair(env_id, 3, FAST_KWARGS.get(env_id, {}), gym.vector.AutoresetMode.NEXT_STEP)
    seeds = [1, 2, 3]
    (o1, _), (o2, _) = native.reset(seed=seeds), sync.reset(seed=seeds)
    np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
    space = native.single_action_space
    rng = np.random.default_rng(7)
    flagged = 0
    for t in range(12):
        lo, hi = space.low.astype(np.float64), space.high.astype(np.float64)
        actions = rng.uniform(lo - 0.5 * (hi - lo), hi + 0.5 * (hi - lo), (3, *space.shape))
        actions[1] = np.clip(actions[1], lo, hi)
        out1, out2 = native.step(actions), sync.step(actions)
        same_step(out1, out2, f"{env_id} step {t}")
        assert not out1[4]["action_clipped"][1]
        flagged += int(out1[4]["action_clipped"].sum())
    assert flagged > 0
    bad = np.zeros((3, *space.shape))
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        native.step(bad)
    with pytest.raises(ValueError, match="shape"):
        native.step(np.zeros((2, *space.shape)))
    native.close()
    sync.close()
    strict = gym.make_vec(
        env_id,
        num_envs=3,
        vectorization_mode="vector_entry_point",
        strict_actions=True,
        **FAST_KWARGS.get(env_id, {}),
    )
    strict.reset(seed=seeds)
    actions = np.tile(info_nominal(strict.unwrapped.single), (3, 1))
    actions[2] = _far_outside(space)
    with pytest.raises(ValueError, match=r"sub-envs \[2\] are outside the action space"):
        strict.step(actions)
    strict.close()


@pytest.mark.parametrize("env_id", ["safe_envs/ACC-v2", "safe_envs/TractorTrailerTurn-v2"])
def test_under_the_shield_the_applied_action_is_in_the_box_and_not_flagged(env_id):
    from safe_envs.shielded import shielded_id

    env = make(shielded_id(env_id))
    _, info = env.reset(seed=0)
    for _ in range(3):
        _, _, term, trunc, info = env.step(_far_outside(env.action_space))
        assert env.action_space.contains(np.asarray(info["shield_applied"], env.action_space.dtype))
        assert info["action_clipped"] is False  # the shield projected it into the box first
        if term or trunc:
            break
    env.close()
