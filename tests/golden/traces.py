"""Recorded reference trajectories: refactors must leave every env and shield's behaviour unchanged.

Each case is an env id, constructor arguments, an optional shield and a step count. A rollout takes
the nominal action every third step and a seeded uniform draw from the action space otherwise, resets
(unseeded) when an episode ends, and records the observation, reward, episode flags and the info keys
of the safety contract and the shield.

Record (only for a deliberate, documented behaviour change, with the reason in the commit message)::

    python -m tests.golden.traces --record

``tests/golden/test_traces.py`` replays every case: discrete fields (:data:`DISCRETE_KEYS`, per-step sizes)
exactly, floats within the cross-machine tolerances of :mod:`tests.tolerance`. The spread of this machine's
replay against the recording, per case and key, is printed by::

    python -m tests.golden.traces --spread
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the ids)
from shields.mitigations import DelayCompensation, DisturbanceObserver, InnovationGate, UncertaintyMargin

DATA = Path(__file__).parent / "data"

INFO_KEYS = (
    "state_estimate",
    "nominal_action",
    "h",
    "cost",
    "violation",
    "success",
    "safety_params",
    "collision",
    "shield_requested",
    "shield_applied",
    "shield_intervened",
    "shield_slack",
    "shield_h",
)

#: Recorded quantities that are discrete (flags, counts, statuses): compared exactly on every machine.
DISCRETE_KEYS = frozenset(
    {"terminated", "truncated", "violation", "success", "collision", "shield_intervened", "shield_status"}
)


def is_discrete(key: str) -> bool:
    """Whether the recorded array ``key`` holds discrete values (flags, statuses or per-step sizes)."""
    return key in DISCRETE_KEYS or key.endswith("__sizes")


@dataclass(frozen=True)
class Case:
    name: str
    env_id: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    shield: str | None = None  # None, "cbf", "mitigated"
    shield_kwargs: dict[str, Any] = field(default_factory=dict)
    steps: int = 200
    seed: int = 7
    num_envs: int = 0  # > 0: a SyncVectorEnv of that many copies under VectorCBFShield


CASES: tuple[Case, ...] = (
    Case("acc", "safe_envs/ACC-v2", steps=300),
    Case("acc_cbf", "safe_envs/ACC-v2", shield="cbf", steps=300),
    Case(
        "acc_random_cbf",
        "safe_envs/ACC-v2",
        {
            "lead_profile": "random",
            "randomize_start": True,
            "state_noise_std": 0.05,
            "barriers": ("headway", "braking", "gap"),
            "mass_scale": 1.2,
        },
        shield="cbf",
        steps=300,
    ),
    Case("acc_newton", "safe_envs/ACC-v2", {"normalize_action": False}, shield="cbf", steps=100),
    Case("acc_switching", "safe_envs/ACCSwitching-v1", {"duration_s": 3.0}, steps=200),
    Case("acc_switching_cbf", "safe_envs/ACCSwitching-v1", {"duration_s": 3.0}, shield="cbf", steps=200),
    Case(
        "acc_switching_preview_cbf",
        "safe_envs/ACCSwitching-v1",
        {"duration_s": 3.0, "shield_model": "oracle_preview", "ice_segments": ((10.0, 60.0),)},
        shield="cbf",
        steps=200,
    ),
    Case(
        "acc_highway",
        "safe_envs/ACCHighway-v0",
        {"duration_s": 3.0, "vehicles_count": 10, "lanes_count": 2},
        steps=40,
    ),
    Case(
        "acc_highway_cbf",
        "safe_envs/ACCHighway-v0",
        {"duration_s": 3.0, "vehicles_count": 10, "lanes_count": 2},
        shield="cbf",
        steps=40,
    ),
    Case("suspension", "safe_envs/ActiveSuspension-v2", {"duration_s": 1.0}, steps=250),
    Case("suspension_cbf", "safe_envs/ActiveSuspension-v2", {"duration_s": 1.0}, shield="cbf", steps=250),
    Case(
        "suspension_iso_cbf",
        "safe_envs/ActiveSuspension-v2",
        {"duration_s": 1.0, "road": "iso", "controller": "skyhook"},
        shield="cbf",
        steps=250,
    ),
    Case("ttr_turn", "safe_envs/TractorTrailerTurn-v2", steps=40),
    Case("ttr_turn_cbf", "safe_envs/TractorTrailerTurn-v2", shield="cbf", steps=60),
    Case(
        "ttr_turn_single_cbf",
        "safe_envs/TractorTrailerTurn-v2",
        {"steering": "single"},
        shield="cbf",
        steps=40,
    ),
    Case("ttr_clutter_cbf", "safe_envs/TractorTrailerClutter-v2", shield="cbf", steps=30),
    Case("ttr_course_cbf", "safe_envs/TractorTrailerCourse-v2", {"n_obstacles": 4}, shield="cbf", steps=30),
    Case("quadrotor", "safe_envs/QuadrotorVIO-v2", {"duration_s": 3.0}, steps=200),
    Case("quadrotor_cbf", "safe_envs/QuadrotorVIO-v2", {"duration_s": 3.0}, shield="cbf", steps=200),
    Case(
        "quadrotor_ideal_cbf", "safe_envs/QuadrotorVIO-v2", {"duration_s": 3.0, "ideal": True}, shield="cbf"
    ),
    Case(
        "quadrotor_mitigated",
        "safe_envs/QuadrotorVIO-v2",
        {"duration_s": 3.0},
        shield="mitigated",
        shield_kwargs={
            "mitigations": [
                UncertaintyMargin(beta=4.0),
                DisturbanceObserver(tau_s=0.5, bound=3.0),
                DelayCompensation(0.18),
                InnovationGate((0.01, 0.01, 0.02, 0.02), (0.002, 0.002, 0.06, 0.06), blend_tau_s=10.0),
            ]
        },
        steps=200,
    ),
    Case(
        "acc_vector",
        "safe_envs/ACC-v2",
        {"randomize_start": True, "lead_profile": "random"},
        steps=150,
        num_envs=3,
    ),
    Case("suspension_vector", "safe_envs/ActiveSuspension-v2", {"duration_s": 0.5}, steps=120, num_envs=2),
    Case("ttr_vector", "safe_envs/TractorTrailerTurn-v2", steps=15, num_envs=2),
)


def _shielded(case: Case) -> gym.Env:
    env = gym.make(case.env_id, **case.kwargs)
    if case.shield == "cbf":
        from shields import CBFShield

        return CBFShield(env, record_time=False, **case.shield_kwargs)
    if case.shield == "mitigated":
        from shields import MitigatedCBFShield

        return MitigatedCBFShield(env, record_time=False, **case.shield_kwargs)
    return env


class _Recorder:
    def __init__(self) -> None:
        self.values: dict[str, list[np.ndarray]] = {}
        self.status: list[str] = []

    def add(self, key: str, value: Any) -> None:
        self.values.setdefault(key, []).append(np.asarray(value, dtype=np.float64).ravel())

    def add_info(self, info: dict[str, Any]) -> None:
        for key in INFO_KEYS:
            if key in info:
                self.add(key, info[key])
        if "shield_status" in info:
            self.status.extend(str(s) for s in np.atleast_1d(info["shield_status"]))

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for key, vals in self.values.items():
            out[key] = np.concatenate(vals)
            out[f"{key}__sizes"] = np.array([v.size for v in vals])
        out["shield_status"] = np.array(self.status, dtype=str)
        return out


def rollout(case: Case) -> dict[str, np.ndarray]:
    """The recorded quantities of one case, as flat arrays (with per-step sizes)."""
    rng = np.random.default_rng(case.seed)
    rec = _Recorder()
    if case.num_envs:
        from shields import VectorCBFShield

        venv = gym.vector.SyncVectorEnv(
            [lambda: gym.make(case.env_id, **case.kwargs) for _ in range(case.num_envs)]
        )
        env: Any = VectorCBFShield(venv, **case.shield_kwargs)
        space = venv.single_action_space
        obs, info = env.reset(seed=case.seed)
        rec.add("obs", obs)
        rec.add_info(info)
        for k in range(case.steps):
            if k % 3 == 0:
                action = np.asarray(info["nominal_action"], dtype=space.dtype)
            else:
                action = rng.uniform(space.low, space.high, (case.num_envs, *space.shape)).astype(space.dtype)
            obs, reward, term, trunc, info = env.step(action)
            for key, val in (("obs", obs), ("reward", reward), ("terminated", term), ("truncated", trunc)):
                rec.add(key, val)
            rec.add_info(info)
        env.close()
        return rec.arrays()
    env = _shielded(case)
    space = env.action_space
    obs, info = env.reset(seed=case.seed)
    rec.add("obs", obs)
    rec.add_info(info)
    for k in range(case.steps):
        if k % 3 == 0:
            action = np.asarray(info["nominal_action"], dtype=space.dtype)
        else:
            action = rng.uniform(space.low, space.high).astype(space.dtype)
        obs, reward, term, trunc, info = env.step(action)
        for key, val in (("obs", obs), ("reward", reward), ("terminated", term), ("truncated", trunc)):
            rec.add(key, val)
        rec.add_info(info)
        if term or trunc:
            obs, info = env.reset()
            rec.add("obs", obs)
            rec.add_info(info)
    env.close()
    return rec.arrays()


def spread(case: Case) -> list[tuple[str, float, float]]:
    """``(key, max |Δ|, max |Δ|/|ref| over |ref| > 1e-12)`` of this machine's replay of ``case`` against its
    recording, for every float key that differs at all (discrete keys must be equal: they raise)."""
    with np.load(DATA / f"{case.name}.npz") as f:
        ref = dict(f)
    got = rollout(case)
    out = []
    for key, value in ref.items():
        if is_discrete(key):
            np.testing.assert_array_equal(got[key], value, err_msg=f"{case.name}: {key}")
            continue
        diff = np.abs(got[key] - value)
        if np.any(diff > 0):
            big = np.abs(value) > 1e-12
            rel = float(np.max(diff[big] / np.abs(value[big]))) if np.any(big) else 0.0
            out.append((key, float(np.max(diff)), rel))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", action="store_true", help="overwrite the recorded traces")
    parser.add_argument(
        "--spread", action="store_true", help="print how far this machine's replay is from the recording"
    )
    parser.add_argument("cases", nargs="*", help="case names (default: all)")
    args = parser.parse_args()
    if args.spread:
        worst = (0.0, 0.0)
        for case in CASES:
            if args.cases and case.name not in args.cases:
                continue
            for key, absolute, relative in spread(case):
                worst = (max(worst[0], absolute), max(worst[1], relative))
                print(f"{case.name:28s} {key:18s} max|Δ| {absolute:.2e}  max|Δ|/|ref| {relative:.2e}")
        print(f"worst: max|Δ| {worst[0]:.2e}, max|Δ|/|ref| {worst[1]:.2e} (discrete fields equal)")
        return
    if not args.record:
        parser.error(
            "pass --record to overwrite the reference traces, or --spread to measure (pytest replays them)"
        )
    DATA.mkdir(exist_ok=True)
    for case in CASES:
        if args.cases and case.name not in args.cases:
            continue
        np.savez_compressed(DATA / f"{case.name}.npz", **rollout(case))
        print(f"recorded {case.name}")


if __name__ == "__main__":
    main()
