"""The batched tractor-trailer's course look-ahead (``safe_envs.tractor_trailer.vector``'s module docstring):
autoresets (``NEXT_STEP``, ``SAME_STEP``), masked resets, reseeds and outside draws from a sub-env's
generator still give what ``N`` single envs in a ``SyncVectorEnv`` give, while the pre-drawn courses
save ``random_courses`` calls."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

if not hasattr(gym.vector, "AutoresetMode"):  # pragma: no cover - gymnasium 0.29
    pytest.skip("natively batched envs need gymnasium >= 1.0", allow_module_level=True)

import safe_envs  # noqa: F401
import safe_envs.tractor_trailer.env as tt_env
import safe_envs.tractor_trailer.vector as tt_vector
from safe_envs.tractor_trailer.courses import Course, random_courses
from safe_envs.tractor_trailer.kinematics import TS, ttr_spec
from tests.safe_envs.vector_compare import make_pair, same_infos, same_step

NEXT, SAME = gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP
COURSE = "safe_envs/TractorTrailerCourse-v2"
N = 4
SEEDS = [100011, 100012, 100013, 100014]


@pytest.fixture(scope="module")
def base() -> Course:
    """A straight reference at 3 m/s (the model's exact solution with zero steering), two obstacles."""
    idx = ttr_spec("multi").idx
    T = 150
    X = np.zeros((T, ttr_spec("multi").n))
    X[:, 0] = 3.0 * TS * np.arange(T)
    X[:, idx["v"]] = 3.0
    U = np.zeros((T - 1, ttr_spec("multi").m))
    obstacles = np.array([[30.0, 1.0], [60.0, -1.0]])
    x0 = X[0] + np.r_[-2.0, -1.5, np.zeros(X.shape[1] - 2)]
    return Course("course", X, U, obstacles, 2, T - 20, x0, np.zeros((0, 2)))


def _fake_course(rng: np.random.Generator, base: Course, n_obstacles: int) -> Course:
    """A cheap stand-in for ``random_course``: the turn shifted and its obstacles moved by draws from
    ``rng``, a random number of draws per course (as ``random_course``'s rejections)."""
    for _ in range(int(rng.integers(1, 4))):  # rejected "tries"
        rng.uniform()
    shift = np.zeros(base.ref_states.shape[1])
    shift[:2] = rng.uniform(-50.0, 50.0, 2)
    obstacles = np.full((n_obstacles, 2), 1.0e4)
    k = min(n_obstacles, len(base.obstacles))
    obstacles[:k] = base.obstacles[:k] + shift[:2] + rng.normal(0.0, 1.0, (k, 2))
    return replace(
        base,
        name="course",
        ref_states=base.ref_states + shift,
        obstacles=obstacles,
        n_real=k,
        x0=base.x0 + shift + np.r_[rng.uniform(-1.0, 1.0, 2), np.zeros(len(shift) - 2)],
    )


@pytest.fixture
def fake_courses(monkeypatch, base):
    """Both envs on :func:`_fake_course`; returns the batch sizes of the batched env's calls."""
    calls: list[int] = []

    def batched(rngs, steering, n_obstacles):
        calls.append(len(rngs))
        return [_fake_course(r, base, n_obstacles) for r in rngs]

    monkeypatch.setattr(tt_vector, "random_courses", batched)
    monkeypatch.setattr(tt_env, "random_course", lambda rng, steering, n: _fake_course(rng, base, n))
    return calls


def _actions(rng, n=N):
    return rng.uniform(-1, 1, (n, 3)).astype(np.float32)


@pytest.mark.parametrize("mode", [NEXT, SAME])
def test_autoresets_with_lookahead_equal_single_envs(fake_courses, mode):
    native, sync = make_pair(
        COURSE, N, {"duration_s": 1.0, "n_obstacles": 2, "nominal_info": False}, mode
    )  # 5 periods
    (o1, i1), (o2, i2) = native.reset(seed=SEEDS), sync.reset(seed=SEEDS)
    np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
    same_infos(i1, i2, "reset")
    rng = np.random.default_rng(100020)
    resets = N
    for t in range(40):
        if t in (2, 9, 13):  # masked resets stagger the sub-envs' episodes
            mask = np.zeros(N, dtype=bool)
            mask[[t % N, (t + 1) % N] if t == 13 else [t % N]] = True
            (o1, i1), (o2, i2) = (e.reset(options={"reset_mask": mask}) for e in (native, sync))
            np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
            same_infos(i1, i2, f"masked reset {t}")
            resets += int(mask.sum())
        if t == 21:  # outside draws from the generators: the pre-drawn courses are stale
            for i in range(N):
                native.np_randoms[i].uniform(size=i + 1)
                sync.envs[i].unwrapped.np_random.uniform(size=i + 1)
        if t == 27:  # a reseed mid-run
            seeds = [100031, None, 100033, None]
            (o1, i1), (o2, i2) = native.reset(seed=seeds), sync.reset(seed=seeds)
            np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
            same_infos(i1, i2, "reseed")
            resets += N
        a = _actions(rng)
        out1, out2 = native.step(a), sync.step(a)
        same_step(out1, out2, f"step {t}")
        if mode == SAME or t < 39:  # NEXT_STEP: the sub-envs ended at step t reset at step t + 1
            resets += int(np.sum(out1[2] | out1[3]))
    for e1, e2 in zip(native.np_randoms, sync.envs, strict=True):  # the generators end where they should
        assert e1.bit_generator.state == e2.unwrapped.np_random.bit_generator.state
    assert resets > 2 * N
    assert sum(fake_courses) >= resets  # every reset's course was drawn, some ahead of time
    assert len(fake_courses) < resets // 2  # the look-ahead saved calls (without it: one per reset event)


@pytest.mark.slow
def test_lookahead_with_real_courses_equals_single_envs():
    """The look-ahead with :func:`random_courses` itself (two sub-envs, staggered by a masked reset)."""
    calls: list[int] = []

    def counting(rngs, steering, n_obstacles):
        calls.append(len(rngs))
        return random_courses(rngs, steering, n_obstacles)

    mp = pytest.MonkeyPatch()
    mp.setattr(tt_vector, "random_courses", counting)
    try:
        native, sync = make_pair(
            COURSE, 2, {"duration_s": 0.6, "n_obstacles": 2, "nominal_info": False}, NEXT
        )  # 3 periods
        seeds = SEEDS[:2]
        (o1, i1), (o2, i2) = native.reset(seed=seeds), sync.reset(seed=seeds)
        same_infos(i1, i2, "reset")
        rng = np.random.default_rng(100040)
        for t in range(7):
            if t == 1:
                mask = np.array([True, False])
                (o1, i1), (o2, i2) = (e.reset(options={"reset_mask": mask}) for e in (native, sync))
                np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
                same_infos(i1, i2, "masked reset")
            a = _actions(rng, 2)
            same_step(native.step(a), sync.step(a), f"step {t}")
    finally:
        mp.undo()
    # reset (both), masked reset (0 now, 1 ahead), 1's autoreset pre-drawn; 0's autoreset: 0 now, 1 ahead
    assert calls == [2, 2, 2]


def test_a_failing_lookahead_draw_does_not_fail_the_reset(monkeypatch, base):
    """``random_courses`` raising (200 rejected tries) on a call with pre-draws: the reset draws its own
    courses alone, from the generators' states before the failed call."""
    calls: list[int] = []

    def flaky(rngs, steering, n_obstacles):
        calls.append(len(rngs))
        out = [_fake_course(r, base, n_obstacles) for r in rngs]
        if len(calls) == 2:
            raise RuntimeError("could not generate a course with a collision-free corridor in 200 tries")
        return out

    monkeypatch.setattr(tt_vector, "random_courses", flaky)
    monkeypatch.setattr(tt_env, "random_course", lambda rng, steering, n: _fake_course(rng, base, n))
    native, sync = make_pair(COURSE, 2, {"duration_s": 1.0, "n_obstacles": 2, "nominal_info": False}, NEXT)
    native.reset(seed=SEEDS[:2])
    sync.reset(seed=SEEDS[:2])
    mask = np.array([True, False])
    (o1, i1), (o2, i2) = (e.reset(options={"reset_mask": mask}) for e in (native, sync))
    assert calls == [2, 2, 1]  # both; sub-env 0 with 1's next (raises); sub-env 0 alone
    np.testing.assert_allclose(o1, o2, atol=1e-6, rtol=0)
    same_infos(i1, i2, "masked reset")
    for g, e in zip(native.np_randoms, sync.envs, strict=True):
        assert g.bit_generator.state == e.unwrapped.np_random.bit_generator.state
