"""The fast path of the batched shielded step equals the generic one: BatchedSafeEnv's fused step and
scatter-free infos (``fast_path``), the compiled plant of ACCVectorEnv, the contiguous row blocks and
the scalar-input closed form of the vector shield, against the hooks, the scatter, the row views and
the backend's batch solve, step by step to 1e-12 (discrete results exactly)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium", minversion="1.0")
pytest.importorskip("numba")

import shields.batch
import shields.fastpath
from safe_envs.acc.vector import ACCVectorEnv
from shields import QPFilter, VectorCBFShield
from tests.safe_envs.vector_compare import same_infos, same_step

N = 8
STEPS = 150


def _generic(monkeypatch: pytest.MonkeyPatch) -> None:
    """Route every solve through the backend's batch path and every row block through NumPy's views."""
    monkeypatch.setattr(shields.fastpath, "_split", None)
    monkeypatch.setattr(
        shields.batch,
        "_scalar_input",
        lambda flt, u, A, b: (np.empty(u.shape), np.zeros(len(u), bool)),
    )


def _trajectory(kwargs: dict, fast: bool) -> list:
    env = ACCVectorEnv(N, **kwargs)
    env.fast_path = fast
    shield = VectorCBFShield(env, record_time=False)
    rng = np.random.default_rng(100002)
    out = [shield.reset(seed=list(range(100000, 100000 + N)))]
    for t in range(STEPS):
        actions = rng.uniform(-0.3, 1.2, (N, 1)).astype(np.float32)  # full throttle and beyond: clipped
        out.append(shield.step(actions))
        if t == STEPS // 2:  # a partial reset in the middle
            mask = np.zeros(N, dtype=bool)
            mask[::3] = True
            out.append(shield.reset(options={"reset_mask": mask}))
    shield.close()
    return out


@pytest.mark.parametrize(
    "kwargs",
    [
        {"randomize_start": True, "duration_s": 1.0, "dt": 0.02},  # the constant lead, truncations
        {"lead_profile": "random", "duration_s": 0.7, "dt": 0.01, "state_noise_std": 0.2},
        {
            "lead_profile": "random",
            "lead_jerk_bound": 30.0,
            "autoreset_mode": "SameStep",
            "duration_s": 0.7,
            "dt": 0.01,
        },
        {"randomize_start": True, "autoreset_mode": "SameStep", "duration_s": 0.8, "mass_scale": 1.2},
    ],
    ids=["constant", "random_noise", "random_jerk_same_step", "constant_same_step_mismatch"],
)
def test_fast_path_equals_the_generic_path(kwargs, monkeypatch):
    fast = _trajectory(kwargs, True)
    _generic(monkeypatch)
    slow = _trajectory(kwargs, False)
    ends = interventions = 0
    for k, (a, b) in enumerate(zip(fast, slow, strict=True)):
        if len(a) == 2:  # a reset
            np.testing.assert_array_equal(a[0], b[0])
            same_infos(a[1], b[1], f"reset {k}")
            continue
        same_step(a, b, f"step {k}")
        ends += int(np.sum(a[2] | a[3]))
        interventions += int(np.sum(a[4].get("shield_intervened", False)))
    assert ends >= N and interventions > 0  # autoresets and active constraints were exercised


@pytest.mark.parametrize("box", [(-1.0, 1.0, 1.0), (-2.5, 0.7, 3.3), (-np.inf, 4.0, 0.2)])
def test_scalar_input_kernel_equals_the_backend_batch(monkeypatch, box):
    """solve_batch for one input: the compiled repeat of the C solver (single-projection rows) and the
    general path (infeasible, vanished rows) give the backend's answers bit for bit, statuses and
    relaxation included (box bounds and weight ``box``)."""
    rng = np.random.default_rng(100003)
    flt = QPFilter(np.array([box[0]]), np.array([box[1]]), solver="native", weights=[box[2]])
    n = 3000
    A = rng.normal(size=(n, 3, 1)) * rng.choice([1e-3, 1.0, 1e3], (n, 3, 1))
    b = rng.normal(size=(n, 3)) * 2.0
    A[:20] = 0.0  # vanished rows: b >= -1e-9 holds, below fails
    b[:20, 0] = np.linspace(-2e-9, 1.0, 20)
    U = rng.uniform(-3.0, 3.0, (n, 1))
    fast = shields.batch.solve_batch(flt, U, A, b)
    _generic(monkeypatch)
    slow = shields.batch.solve_batch(flt, U, A, b)
    np.testing.assert_array_equal(fast.status, slow.status)
    np.testing.assert_array_equal(fast.u, slow.u)
    np.testing.assert_array_equal(fast.slack, slow.slack)
    assert 0 < np.count_nonzero(fast.status) < n  # optimal and relaxed problems both occur
