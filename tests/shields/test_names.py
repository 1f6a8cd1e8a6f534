"""One word per concept: ``codegen`` for the code-generation mode, distinct names for the batched QP and MPC."""

from __future__ import annotations

import gymnasium as gym
import pytest

import safe_envs  # noqa: F401


def test_codegen_names_the_code_generation_mode_and_backend_is_a_deprecated_alias():
    sm = gym.make("safe_envs/ACC-v2").unwrapped.safety_model
    assert sm.codegen in ("native", "casadi")
    with pytest.warns(DeprecationWarning, match="SafetyModel.codegen"):
        assert sm.backend == sm.codegen


def test_batched_qp_and_batched_mpc_have_distinct_names():
    from safe_envs.tractor_trailer import mpc_batch
    from shields import batch

    assert batch.solve_qp_batch is batch.solve_batch
    assert mpc_batch.solve_mpc_batch is mpc_batch.solve_batch
    assert batch.solve_qp_batch is not mpc_batch.solve_mpc_batch
    assert "solve_qp_batch" in batch.__all__ and "solve_mpc_batch" in mpc_batch.__all__
