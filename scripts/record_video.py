"""Record a video of one shielded episode under the env's nominal action (``docs/envs/tractor_trailer.md``).

Example::

    python -m scripts.record_video --env safe_envs/TractorTrailerCourse-v2 --out results/video

The stack is ``RecordVideo(CBFShield(gym.make(env, render_mode="rgb_array")))``; the policy is the env's
nominal controller (``info["nominal_action"]``), filtered by the shield. Gymnasium's ``RecordVideo``
writes ``<out>/<slug>-episode-0.mp4`` with moviepy (``pip install "safe-envs[render]"``); without
moviepy the frames are written as ``<out>/<slug>-NNNN.png`` instead, and the script says so. Rendering
runs headless (``SDL_VIDEODRIVER=dummy``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401
from safe_envs.core.render import require_pygame
from shields import CBFShield


def _save_png(frame: np.ndarray, path: Path) -> None:
    pg = require_pygame()
    pg.image.save(pg.surfarray.make_surface(np.transpose(frame, (1, 0, 2))), str(path))


def record(env_id: str, out: Path, seed: int = 0, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one shielded nominal episode of ``env_id`` and write its video (or PNG frames) under ``out``.

    Returns a summary: the files written, steps, violations, shield interventions and the minimum
    barrier value over the episode.
    """
    slug = env_id.split("/")[-1]
    have_moviepy = importlib.util.find_spec("moviepy") is not None
    if not have_moviepy:
        out.mkdir(parents=True, exist_ok=True)  # RecordVideo makes its own folder
    env: gym.Env = CBFShield(gym.make(env_id, render_mode="rgb_array", **(env_kwargs or {})))
    if have_moviepy:
        from gymnasium.wrappers import RecordVideo

        env = RecordVideo(env, str(out), name_prefix=slug, disable_logger=True)
    _, info = env.reset(seed=seed)
    frames_written = 0
    if not have_moviepy:
        _save_png(env.render(), out / f"{slug}-{frames_written:04d}.png")  # type: ignore[arg-type]
        frames_written += 1
    steps = violations = interventions = 0
    min_h = float(np.min(info["h"]))
    done = False
    while not done:
        _, _, term, trunc, info = env.step(info["nominal_action"])
        done = term or trunc
        steps += 1
        violations += int(info["violation"])
        interventions += int(info.get("shield_intervened", False))
        min_h = min(min_h, float(np.min(info["h"])))
        if not have_moviepy:
            _save_png(env.render(), out / f"{slug}-{frames_written:04d}.png")  # type: ignore[arg-type]
            frames_written += 1
    fps = env.metadata.get("render_fps")
    env.close()
    files = sorted(str(p) for p in out.glob(f"{slug}*.mp4" if have_moviepy else f"{slug}-*.png"))
    return {
        "env": env_id,
        "seed": seed,
        "format": "mp4" if have_moviepy else "png frames (moviepy is not installed)",
        "fps": fps,
        "files": files if have_moviepy else [files[0], "...", files[-1]] if len(files) > 2 else files,
        "frames": steps + 1,
        "steps": steps,
        "violations": violations,
        "shield_interventions": interventions,
        "min_h": min_h,
        "success": bool(info["success"]),
    }


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="safe_envs/TractorTrailerCourse-v2", help="registered env id")
    parser.add_argument("--out", default="results/video", help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="reset seed")
    parser.add_argument("--env-kwargs", default="{}", help="JSON dict of constructor arguments")
    args = parser.parse_args(argv)
    summary = record(args.env, Path(args.out), args.seed, json.loads(args.env_kwargs))
    if "png" in summary["format"]:
        print("moviepy is not installed: wrote PNG frames instead of a video (pip install moviepy)")
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
