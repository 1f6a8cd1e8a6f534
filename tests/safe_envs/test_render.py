"""Rendering of every registered env: frame size and dtype, non-blank, deterministic, human mode,
``RecordVideo`` and SB3's ``make_vec_env`` (which asks for ``render_mode="rgb_array"``)."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless: "human" windows go to SDL's dummy driver

import gymnasium as gym
import numpy as np
import pytest

import safe_envs
from safe_envs.core import RENDER_MODES
from tests.safe_envs.fast_kwargs import FAST_KWARGS

pytest.importorskip("pygame")

FRAME_SIZES = {  # (height, width), as documented on each env's docs page
    "safe_envs/ACC-v2": (200, 600),
    "safe_envs/TractorTrailerTurn-v2": (400, 600),
    "safe_envs/TractorTrailerClutter-v2": (400, 600),
    "safe_envs/TractorTrailerCourse-v2": (400, 600),
    "safe_envs/ActiveSuspension-v2": (400, 600),
    "safe_envs/ACCSwitching-v1": (200, 600),
    "safe_envs/ACCHighway-v0": (150, 600),
    "safe_envs/QuadrotorVIO-v2": (600, 600),
}
STEPS = 3


def _frames(env_id: str, seed: int = 0) -> list[np.ndarray]:
    env = gym.make(env_id, render_mode="rgb_array", **FAST_KWARGS[env_id])
    _, info = env.reset(seed=seed)
    frames = [env.render()]
    for _ in range(STEPS):
        _, _, term, trunc, info = env.step(info["nominal_action"])
        frames.append(env.render())
        if term or trunc:
            break
    env.close()
    return frames


def test_every_id_has_a_documented_frame_size():
    assert sorted(FRAME_SIZES) == sorted(safe_envs.ENV_IDS)


@pytest.mark.parametrize("env_id", sorted(safe_envs.ENV_IDS))
def test_rgb_array_frames(env_id):
    env = gym.make(env_id, **FAST_KWARGS[env_id])
    assert env.metadata["render_modes"] == RENDER_MODES
    assert env.metadata["render_fps"] == pytest.approx(1.0 / env.unwrapped.dt)
    env.close()
    frames = _frames(env_id)
    assert len(frames) == STEPS + 1
    for f in frames:
        assert isinstance(f, np.ndarray) and f.dtype == np.uint8
        assert f.shape == (*FRAME_SIZES[env_id], 3)
        assert f.std() > 5.0  # non-blank: drawn shapes on a background
        assert len(np.unique(f.reshape(-1, 3), axis=0)) > 3


@pytest.mark.parametrize("env_id", sorted(safe_envs.ENV_IDS))
def test_frames_are_deterministic_and_follow_the_state(env_id):
    a, b = _frames(env_id, seed=3), _frames(env_id, seed=3)
    for fa, fb in zip(a, b, strict=True):
        np.testing.assert_array_equal(fa, fb)
    assert any(not np.array_equal(a[0], f) for f in a[1:])  # the frame shows the state, which moves


@pytest.mark.parametrize("env_id", sorted(safe_envs.ENV_IDS))
def test_rendering_does_not_change_the_trajectory(env_id):
    def run(render: bool) -> list[np.ndarray]:
        kwargs = dict(FAST_KWARGS[env_id], render_mode="rgb_array") if render else FAST_KWARGS[env_id]
        env = gym.make(env_id, **kwargs)
        obs, info = env.reset(seed=5)
        out = [obs]
        for _ in range(STEPS):
            if render:
                env.render()
            obs, _, term, trunc, info = env.step(info["nominal_action"])
            out.append(obs)
            if term or trunc:
                break
        env.close()
        return out

    for x, y in zip(run(False), run(True), strict=True):
        np.testing.assert_array_equal(x, y)


def test_render_without_mode_warns_and_returns_none():
    env = gym.make("safe_envs/ACC-v2", disable_env_checker=True)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.unwrapped.render() is None


def test_render_before_reset_raises():
    env = gym.make("safe_envs/ACC-v2", render_mode="rgb_array", disable_env_checker=True)
    with pytest.raises(gym.error.ResetNeeded):
        env.unwrapped.render()


@pytest.mark.parametrize("env_id", ["safe_envs/ACC-v2", "safe_envs/TractorTrailerTurn-v2"])
def test_human_mode_constructs_and_shows_frames(env_id):
    """Constructing never needs a display; frames go to a window (SDL's dummy driver here)."""
    env = gym.make(env_id, render_mode="human", **FAST_KWARGS[env_id])
    assert env.render_mode == "human"
    _, info = env.reset(seed=0)
    env.step(info["nominal_action"])
    assert env.render() is None
    assert env.unwrapped._viewer.window is not None
    env.close()
    assert env.unwrapped._viewer is None


def test_human_mode_without_a_display_says_so(monkeypatch):
    pygame = pytest.importorskip("pygame")

    def no_display(*args, **kwargs):
        raise pygame.error("No available video device")

    monkeypatch.setattr(pygame.display, "set_mode", no_display)
    env = gym.make("safe_envs/ACC-v2", render_mode="human")  # construction needs no display
    with pytest.raises(gym.error.Error, match=r"needs a display.*rgb_array"):
        env.reset(seed=0)
    env.close()


def test_missing_pygame_raises_dependency_not_installed(monkeypatch):
    import builtins

    from safe_envs.core.render import require_pygame

    real_import = builtins.__import__

    def no_pygame(name, *args, **kwargs):
        if name == "pygame":
            raise ImportError("no pygame")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pygame)
    with pytest.raises(gym.error.DependencyNotInstalled, match=r"safe-envs\[render\]"):
        require_pygame()


def test_record_video_of_a_shielded_episode(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    from shields import CBFShield

    env_id = "safe_envs/TractorTrailerTurn-v2"
    env = gym.make(env_id, render_mode="rgb_array", duration_s=1.0)
    env = RecordVideo(
        CBFShield(env, record_time=False), str(tmp_path / "video"), name_prefix="turn", disable_logger=True
    )
    _, info = env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(info["nominal_action"])
        done = term or trunc
    env.close()
    videos = sorted((tmp_path / "video").glob("*.mp4"))
    assert [v.name for v in videos] == ["turn-episode-0.mp4"]
    assert videos[0].stat().st_size > 1000


@pytest.mark.parametrize("env_id", sorted(safe_envs.ENV_IDS))
def test_sb3_make_vec_env(env_id):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(env_id, n_envs=1, seed=0, env_kwargs=FAST_KWARGS[env_id])
    venv.reset()
    frame = venv.render()
    assert frame is not None and frame.shape == (*FRAME_SIZES[env_id], 3)
    venv.step(np.array([venv.action_space.sample() * 0]))
    venv.close()


@pytest.mark.parametrize("moviepy", [True, False])
def test_record_video_script(tmp_path, monkeypatch, moviepy):
    """``python -m scripts.record_video``: an mp4 with moviepy, else one PNG per frame (and says so)."""
    import importlib.util

    from scripts import record_video

    if moviepy:
        pytest.importorskip("moviepy")
    else:
        real = importlib.util.find_spec
        monkeypatch.setattr(
            record_video.importlib.util, "find_spec", lambda n, *a: None if n == "moviepy" else real(n, *a)
        )
    summary = record_video.record(
        "safe_envs/TractorTrailerTurn-v2", tmp_path / "v", env_kwargs={"duration_s": 0.6}
    )
    assert summary["steps"] == 3 and summary["violations"] == 0
    if moviepy:
        assert summary["format"] == "mp4" and list((tmp_path / "v").glob("*.mp4"))
    else:
        assert "moviepy is not installed" in summary["format"]
        assert len(list((tmp_path / "v").glob("*.png"))) == summary["frames"] == 4


def test_shield_overlay_shows_status_intervention_and_critical_barrier():
    """CBFShield.render(): the env's frame with the shield strips on top (shields.overlay)."""
    from shields import CBFShield
    from shields.overlay import LEGEND_HEIGHT, STRIPS_HEIGHT

    env = CBFShield(gym.make("safe_envs/ACC-v2", render_mode="rgb_array"), record_time=False)
    env.reset(seed=0)
    before = env.render()
    assert before.shape == env.unwrapped.render().shape and before.dtype == np.uint8
    np.testing.assert_array_equal(before[-19:-9, 1:11], 120)  # grey: no step yet
    steps = 0
    while True:  # full throttle until the shield brakes
        *_, info = env.step(env.action_space.high)
        steps += 1
        if info["shield_intervened"]:
            break
    frame = env.render()
    assert info["shield_status"] == "optimal" and info["shield_intervened"]
    np.testing.assert_array_equal(frame[-15, 5], (40, 170, 70))  # green status square
    assert tuple(frame[-15, 20]) == (250, 140, 30)  # orange intervention bar
    top = STRIPS_HEIGHT + LEGEND_HEIGHT  # the strips and the legend above them
    np.testing.assert_array_equal(frame[:-top], env.unwrapped.render()[:-top])  # the rest is the env's frame
    k = int(np.argmin(info["shield_h"]))
    cell = (frame.shape[1] - 2) // len(info["shield_h"])
    assert tuple(frame[-8, 1 + k * cell + 1]) == (255, 255, 255)  # the most critical barrier is framed
    again = CBFShield(gym.make("safe_envs/ACC-v2", render_mode="rgb_array"), record_time=False)
    again.reset(seed=0)
    for _ in range(steps):
        again.step(again.action_space.high)
    np.testing.assert_array_equal(again.render(), frame)  # deterministic


@pytest.mark.parametrize(
    ("env_id", "unit"), [("safe_envs/ACC-v2", " m"), ("safe_envs/TractorTrailerTurn-v2", None)]
)
def test_shield_overlay_legend_explains_colours_correction_and_critical_barrier(env_id, unit):
    """The legend's entries name the status colours, the correction in action units and the critical
    barrier with its value and units; it is drawn above the strips at the env's default frame size."""
    from shields import CBFShield
    from shields.overlay import LEGEND_HEIGHT, STRIPS_HEIGHT, draw_shield_overlay, shield_legend

    env = CBFShield(gym.make(env_id, render_mode="rgb_array"), record_time=False)
    env.reset(seed=0)
    for _ in range(5):
        *_, info = env.step(env.action_space.high)
    frame = env.render()
    model = env.safety_model
    units = tuple(b.units for b in model.barriers)
    line1, line2 = shield_legend(info, 2.0, model.barrier_names, units)
    words = [e.text for e in line1]
    assert words[:5] == ["status", "optimal", "relaxed", "infeasible", "invalid"]
    assert [e.marked for e in line1[1:5]] == [
        info["shield_status"] == s for s in ("optimal", "relaxed", "infeasible", "invalid_input")
    ]
    assert line1[1].swatch == (40, 170, 70) and line1[4].swatch == (200, 40, 200)
    k = int(np.argmin(info["shield_h"]))
    assert line2[0].text.startswith(f"bar: |u - u_req| = {info['shield_intervention']:.3g} action units")
    assert line2[0].text.endswith(f"{100 * info['shield_intervention'] / 2.0:.0f}% of box diagonal")
    expected_unit = unit if unit is not None else f" {units[k]}"
    assert (
        line2[1].text
        == f"| framed, critical: {model.barrier_names[k]} h = {info['shield_h'][k]:.3g}{expected_unit}"
    )
    raw = env.unwrapped.render()
    assert frame.shape == raw.shape
    h, w = raw.shape[:2]
    diagonal = float(np.linalg.norm(env.filter.u_high - env.filter.u_low))
    plain = draw_shield_overlay(raw, info, diagonal, model.barrier_names, units, legend=False)
    np.testing.assert_array_equal(frame[-STRIPS_HEIGHT:], plain[-STRIPS_HEIGHT:])  # the strips are unchanged
    band = slice(h - STRIPS_HEIGHT - LEGEND_HEIGHT, h - STRIPS_HEIGHT)
    assert np.any(frame[band] != plain[band])  # the legend is drawn where plain has the env's frame
    text = frame[band, 60:]  # right of the first swatch: the words are white on the darkened band
    assert np.sum(np.all(text >= 200, axis=-1)) > 200
    assert np.sum(np.all(frame[band][3:12] == (40, 170, 70), axis=-1)) == 81  # the 9x9 optimal swatch
    import pygame

    pygame.font.quit()  # another renderer (highway-env's close) quit the font module and started it again
    pygame.font.init()
    np.testing.assert_array_equal(env.render(), frame)
    small = draw_shield_overlay(raw[:100, :300], info, diagonal, model.barrier_names, units)
    np.testing.assert_array_equal(
        small[:-STRIPS_HEIGHT], raw[: 100 - STRIPS_HEIGHT, :300]
    )  # too small: strips only
    env.close()
