"""Partial resets (``reset(options={"reset_mask": mask})``) through the vector shield and statistics.

The sub-envs not reset keep their state, so the shield must keep filtering them at their own last
estimates and the statistics must keep their running episodes: each sub-env of the vector stack equals
a single shielded env with the same seed, reset at the same step.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

if not hasattr(gym.vector, "AutoresetMode"):  # pragma: no cover - gymnasium 0.29
    pytest.skip("partial resets need gymnasium >= 1.0", allow_module_level=True)

import safe_envs  # noqa: F401
from shields import CBFShield, RecordSafetyStatistics, VectorCBFShield, VectorRecordSafetyStatistics

ACC = "safe_envs/ACC-v2"
KW = {"dt": 0.2, "duration_s": 4.0, "randomize_start": True}  # 20-step episodes
N = 3
SEEDS = [100003, 100011, 100017]


def _stacks():
    vec = gym.make_vec(ACC, num_envs=N, vectorization_mode="sync", **KW)
    singles = [RecordSafetyStatistics(CBFShield(gym.make(ACC, **KW))) for _ in range(N)]
    return VectorRecordSafetyStatistics(VectorCBFShield(vec)), singles


def test_partial_reset_keeps_the_other_sub_envs_shielded_at_their_own_state():
    vec, singles = _stacks()
    vec.reset(seed=SEEDS)
    for env, seed in zip(singles, SEEDS, strict=True):
        env.reset(seed=seed)
    rng = np.random.default_rng(100000)
    summaries = interventions = 0
    pending = np.zeros(N, dtype=bool)  # NEXT_STEP: the vector env resets a finished sub-env next step
    for k in range(30):
        if k in (6, 23):  # restart sub-env 1 (then 0 and 2) mid-episode, the others go on
            mask = np.array([k == 23, k == 6, k == 23]) & ~pending
            _, rinfo = vec.reset(options={"reset_mask": mask})
            for i in np.flatnonzero(mask):
                _, info = singles[i].reset()
                np.testing.assert_array_equal(rinfo["state_estimate"][i], info["state_estimate"])
        actions = rng.uniform(-1, 1, (N, 1)).astype(np.float32)
        actions[:, 0] = np.where(rng.random(N) < 0.5, 1.0, actions[:, 0])  # full throttle: the shield acts
        _, rew, term, trunc, infos = vec.step(actions)
        interventions += int(np.sum(infos["shield_intervened"]))
        for i, env in enumerate(singles):
            if pending[i]:
                _, info = env.reset()
                pending[i] = False
                np.testing.assert_array_equal(infos["state_estimate"][i], info["state_estimate"])
                continue
            _, r, te, tr, info = env.step(actions[i])
            assert (bool(term[i]), bool(trunc[i])) == (te, tr)
            np.testing.assert_allclose(infos["shield_applied"][i], info["shield_applied"], atol=1e-6, rtol=0)
            np.testing.assert_allclose(infos["state_estimate"][i], info["state_estimate"], atol=1e-9, rtol=0)
            np.testing.assert_allclose(rew[i], r, atol=1e-6, rtol=0)
            if te or tr:
                pending[i] = True
                assert infos["_safety"][i]
                for key in ("r", "l", "violation_steps", "min_h", "intervention_rate", "mean_correction"):
                    np.testing.assert_allclose(infos["safety"][key][i], info["safety"][key], atol=1e-9)
                summaries += 1
    assert summaries == 3  # 0 and 2 ran through sub-env 1's restart, then 1 finished its new episode
    assert interventions >= 5  # the shield acted, so wrong states would change the applied actions


def test_malformed_reset_mask_is_refused_before_any_state_changes():
    vec, _ = _stacks()
    vec.reset(seed=SEEDS)
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.array([1, 0, 1])})
