"""Regenerate the images of the docs site (``docs/img/*.png``, shown in ``docs/gallery.md``).

Example::

    python -m scripts.make_doc_figures            # writes docs/img/
    python -m scripts.make_doc_figures --out /tmp/img --skip-trace

Frames: one per env family, ``gym.make(id, render_mode="rgb_array")`` under :class:`shields.CBFShield`
(so the shield overlay is drawn), ``render()`` after a few steps of the env's nominal action
(``info["nominal_action"]``) from ``reset(seed=0)``; frames wider than ``--max-width`` px are
downscaled (pygame ``smoothscale``) and saved as PNG with pygame (``pip install "safe-envs[render]"``).
Trace: the ACC evaluation figure of ``safe-envs-evaluate`` (barrier values and actions of the "max"
policy with the shield off and on, seed 0; ``safe_envs.evaluation.plots.plot_trace``, needs the
``plot`` extra). Rendering runs headless (``SDL_VIDEODRIVER=dummy``).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401
from safe_envs.core.render import require_pygame
from safe_envs.evaluation.runner import run_episode
from shields import CBFShield, get_safety_model

# (env id, nominal steps before the frame, file name)
FRAMES: tuple[tuple[str, int, str], ...] = (
    ("safe_envs/ACC-v2", 150, "acc.png"),
    ("safe_envs/TractorTrailerCourse-v2", 120, "tractor_trailer_course.png"),
    ("safe_envs/ActiveSuspension-v2", 120, "suspension.png"),
    ("safe_envs/QuadrotorVIO-v2", 150, "quadrotor.png"),
)


def shielded_frame(env_id: str, steps: int, seed: int = 0) -> np.ndarray:
    """The ``rgb_array`` frame (``(H, W, 3)`` uint8) of ``env_id`` under the shield after ``steps``
    nominal steps (fewer if the episode ends first)."""
    env = CBFShield(gym.make(env_id, render_mode="rgb_array"))
    if steps > 0:
        run_episode(env, "nominal", seed, on_step=lambda t, *_: t + 1 >= steps)
    else:
        env.reset(seed=seed)
    frame = np.asarray(env.render())
    env.close()
    return frame


def save_png(frame: np.ndarray, path: Path, max_width: int) -> Path:
    """Save ``frame`` as PNG, downscaled (aspect kept) to at most ``max_width`` px wide."""
    pg = require_pygame()
    surface = pg.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
    h, w = frame.shape[:2]
    if w > max_width:
        surface = pg.transform.smoothscale(surface, (max_width, round(h * max_width / w)))
    pg.image.save(surface, str(path))
    return path


def acc_trace(path: Path) -> Path:
    """The ACC evaluation figure (policy "max", shield off and on, seed 0) into ``path``."""
    from safe_envs.evaluation.plots import plot_trace
    from safe_envs.evaluation.runner import run_grid

    env_id = "safe_envs/ACC-v2"
    record = [(env_id, "max", s, 0) for s in ("off", "on")]
    grid = run_grid([env_id], ["max"], ("off", "on"), [0], record=record, progress=False)
    traces = {f"max, shield {s}": grid.recorded[env_id, "max", s, 0].trace() for s in ("off", "on")}
    probe = gym.make(env_id)
    names = get_safety_model(probe).barrier_names
    probe.close()
    return plot_trace(path, env_id, traces, names)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Parse the options, write the images, print and return ``{file: (height, width)}``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/img", help="output folder (default: docs/img)")
    parser.add_argument("--max-width", type=int, default=600, help="downscale wider frames (px)")
    parser.add_argument("--skip-trace", action="store_true", help="frames only (no matplotlib)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Any] = {}
    for env_id, steps, name in FRAMES:
        frame = shielded_frame(env_id, steps)
        save_png(frame, out / name, args.max_width)
        written[str(out / name)] = frame.shape[:2]
    if not args.skip_trace:
        written[str(acc_trace(out / "acc_trace.png"))] = "figure"
    for file, size in written.items():
        print(file, size)
    return written


if __name__ == "__main__":
    main()
