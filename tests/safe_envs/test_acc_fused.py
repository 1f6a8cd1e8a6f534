"""The fused ACC kernels (safe_envs.acc.fused): the benchmark's compiled reference against the library's
shielded batched step, and the env's fused step against its NumPy hooks."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium", minversion="1.0")
pytest.importorskip("numba")

from safe_envs.acc.fused import ReferenceConstants, reference_step
from safe_envs.acc.vector import ACCVectorEnv
from shields import VectorCBFShield

N = 64


def _shielded(**kwargs):
    return VectorCBFShield(ACCVectorEnv(num_envs=N, **kwargs), record_time=False)


def test_reference_equals_the_library_step():
    """Per sub-env and step: the reference's applied action, true barriers, reward and next state equal
    the shielded ACCVectorEnv's to 1e-9 (every step with at least one intervention somewhere)."""
    env = _shielded(randomize_start=True, nominal_info=False)
    consts = ReferenceConstants.from_env(env.unwrapped.single)
    _, infos = env.reset(seed=100000)
    rng = np.random.default_rng(100000)
    compared = intervened = 0
    for _ in range(120):
        x = np.array(infos["state_estimate"], dtype=np.float64)  # a copy: the kernel works in place
        v_lead = np.array(infos["safety_params"][:, 0], dtype=np.float64)
        req = rng.uniform(-1.0, 1.0, (N, 1)).astype(np.float32)
        u, h, r, infeasible = reference_step(consts, x, v_lead, np.zeros(N), req[:, 0].astype(np.float64))
        restarting = env.unwrapped._autoreset.copy()  # these sub-envs reset this step: not compared
        _, rewards, term, trunc, infos = env.step(req)
        assert infeasible == 0
        rows = ~restarting
        np.testing.assert_allclose(u[rows], infos["shield_applied"][rows, 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(h[rows], infos["h"][rows], rtol=0, atol=1e-9)
        np.testing.assert_allclose(r[rows], rewards[rows], rtol=0, atol=1e-9)
        np.testing.assert_allclose(x[rows], infos["state_estimate"][rows], rtol=0, atol=1e-9)
        np.testing.assert_allclose(v_lead[rows], infos["safety_params"][rows, 0], rtol=0, atol=1e-9)
        compared += int(rows.sum())
        intervened += int(infos["shield_intervened"][rows].sum())
    assert compared > 100 * N // 2
    assert intervened > 0  # the QP's rows were active, not only the box


def test_reference_refuses_other_barriers():
    env = ACCVectorEnv(num_envs=2, lead_profile="random")
    with pytest.raises(ValueError, match="lead_model"):
        ReferenceConstants.from_env(env.single)
