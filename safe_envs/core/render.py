"""Drawing helpers shared by the env renderers: an offscreen canvas in world units and a display window.

Frames are drawn with pygame (pygame-ce, the library of Gymnasium's classic-control envs and of
highway-env) on an offscreen ``Surface``: ``render_mode="rgb_array"`` needs no display and works under
``SDL_VIDEODRIVER=dummy``. pygame is an optional dependency (``pip install "safe-envs[render]"``),
imported only when a frame is drawn. Drawing reads the env's state and never its ``np_random``.
See ``docs/envs/*.md`` ("Rendering") for what each env draws.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled, Error

__all__ = ["Canvas", "HumanViewer", "require_pygame", "superellipse"]

Color = tuple[int, int, int]
Point = Sequence[float] | np.ndarray
"""A point, world or pixel units: a pair of numbers."""

BACKGROUND: Color = (245, 245, 240)
INK: Color = (30, 30, 30)


def require_pygame() -> Any:
    """The ``pygame`` module, or Gymnasium's ``DependencyNotInstalled`` naming the extra to install."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError as e:
        raise DependencyNotInstalled(
            'rendering needs pygame; install it with `pip install "safe-envs[render]"` (pygame-ce)'
        ) from e
    return pygame


class Canvas:
    """An offscreen ``width × height`` px frame with a world-to-pixel map (world y points up).

    Pixel ``(u, v) = (u0 + scale (x − cx), v0 − scale_y (y − cy))`` where ``(cx, cy)`` (world units)
    is drawn at the frame centre, or at ``anchor`` (px) when given; ``scale`` is px per world unit and
    ``scale_y`` (default ``scale``) lets a schematic stretch the vertical axis.
    """

    def __init__(
        self,
        width: int,
        height: int,
        scale: float,
        centre: Point = (0.0, 0.0),
        anchor: Point | None = None,
        scale_y: float | None = None,
        background: Color = BACKGROUND,
    ) -> None:
        self.pg = require_pygame()
        self.width, self.height = int(width), int(height)
        self.scale = float(scale)
        self.scale_y = self.scale if scale_y is None else float(scale_y)
        self.centre = (float(centre[0]), float(centre[1]))
        self.anchor = (self.width / 2, self.height / 2) if anchor is None else (anchor[0], anchor[1])
        self.surface = self.pg.Surface((self.width, self.height))
        self.surface.fill(background)

    # ------------------------------------------------------------------ coordinates
    def px(self, x: float, y: float) -> tuple[int, int]:
        """Pixel of world point ``(x, y)`` (rounded, so equal states give equal frames)."""
        u = self.anchor[0] + self.scale * (x - self.centre[0])
        v = self.anchor[1] - self.scale_y * (y - self.centre[1])
        return round(u), round(v)

    def visible(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Whether world point ``(x, y)`` lies within ``margin`` (world units) of the frame."""
        u = self.anchor[0] + self.scale * (x - self.centre[0])
        v = self.anchor[1] - self.scale_y * (y - self.centre[1])
        m = margin * self.scale
        return -m <= u <= self.width + m and -m <= v <= self.height + m

    # ------------------------------------------------------------------ world-unit primitives
    def polyline(self, points: Iterable[Point], color: Color, width: int = 1) -> None:
        """Open polyline through world points (skipped with fewer than two points)."""
        pts = [self.px(p[0], p[1]) for p in points]
        if len(pts) >= 2:
            self.pg.draw.lines(self.surface, color, False, pts, width)

    def polygon(self, points: Iterable[Point], color: Color, width: int = 0) -> None:
        """Closed polygon (``width=0``: filled) through world points."""
        self.pg.draw.polygon(self.surface, color, [self.px(p[0], p[1]) for p in points], width)

    def circle(self, x: float, y: float, radius: float, color: Color, width: int = 0) -> None:
        """Circle of world radius ``radius`` (``width=0``: filled; at least 1 px)."""
        r = max(1, round(radius * self.scale))
        self.pg.draw.circle(self.surface, color, self.px(x, y), r, width)

    def dot(self, x: float, y: float, radius_px: int, color: Color, width: int = 0) -> None:
        """A marker of ``radius_px`` pixels at world point ``(x, y)``."""
        self.pg.draw.circle(self.surface, color, self.px(x, y), radius_px, width)

    def box(
        self,
        start: Point,
        direction: Point,
        length: float,
        width: float,
        color: Color,
        outline: int = 0,
    ) -> None:
        """Rectangle from ``start`` along the unit ``direction`` for ``length``, ``width`` wide (world)."""
        ex, ey = float(direction[0]), float(direction[1])
        nx, ny = -ey * width / 2, ex * width / 2
        sx, sy = float(start[0]), float(start[1])
        fx, fy = sx + length * ex, sy + length * ey
        self.polygon(
            [(sx + nx, sy + ny), (fx + nx, fy + ny), (fx - nx, fy - ny), (sx - nx, sy - ny)], color, outline
        )

    # ------------------------------------------------------------------ pixel-unit primitives
    def line_px(self, a: Point, b: Point, color: Color, width: int = 1) -> None:
        """Straight line between two pixel positions."""
        self.pg.draw.line(self.surface, color, (round(a[0]), round(a[1])), (round(b[0]), round(b[1])), width)

    def rect_px(self, left: float, top: float, w: float, h: float, color: Color, width: int = 0) -> None:
        """Axis-aligned rectangle in pixels (``width=0``: filled)."""
        self.pg.draw.rect(
            self.surface, color, self.pg.Rect(round(left), round(top), round(w), round(h)), width
        )

    def text(self, s: str, u: float, v: float, color: Color = INK, size: int = 18) -> None:
        """Text with its top-left corner at pixel ``(u, v)`` (pygame's default font)."""
        if not self.pg.font.get_init():  # first use, or pygame.quit() ran (highway-env's close does)
            self.pg.font.init()
            _FONTS.clear()
        try:
            img = _font(self.pg, size).render(s, True, color)
        except self.pg.error:  # the font module was quit and initialised again since the font was made
            _FONTS.clear()
            img = _font(self.pg, size).render(s, True, color)
        self.surface.blit(img, (round(u), round(v)))

    def to_array(self) -> np.ndarray:
        """The frame as an ``(height, width, 3)`` ``uint8`` RGB array (a copy)."""
        return np.ascontiguousarray(np.transpose(self.pg.surfarray.array3d(self.surface), (1, 0, 2)))


_FONTS: dict[int, Any] = {}


def _font(pg: Any, size: int) -> Any:
    if size not in _FONTS:
        _FONTS[size] = pg.font.Font(None, size)
    return _FONTS[size]


def superellipse(a1: float, a2: float, level: float, n: int = 4, points: int = 120) -> np.ndarray:
    """``(points, 2)`` boundary of ``(x/a1)^n + (y/a2)^n = level`` about the origin (world units)."""
    t = np.linspace(0.0, 2.0 * math.pi, points, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    r = level ** (1.0 / n)
    e = 2.0 / n
    return np.stack([a1 * r * np.sign(c) * np.abs(c) ** e, a2 * r * np.sign(s) * np.abs(s) ** e], axis=1)


class HumanViewer:
    """A display window that shows ``(H, W, 3)`` frames at ``fps`` (Gymnasium's ``"human"`` mode).

    The window opens on the first frame, so constructing an env with ``render_mode="human"`` never
    needs a display; without one (and without ``SDL_VIDEODRIVER=dummy``) the first frame raises
    Gymnasium's ``Error`` saying so.
    """

    def __init__(self, title: str) -> None:
        self.title = title
        self.window: Any = None
        self.clock: Any = None

    def show(self, frame: np.ndarray, fps: float | None) -> None:
        """Draw ``frame`` in the window and wait for the next tick of ``fps`` frames per second."""
        pg = require_pygame()
        h, w = frame.shape[:2]
        if self.window is None:
            try:
                pg.display.init()
                self.window = pg.display.set_mode((w, h))
            except pg.error as e:
                raise Error(
                    f"render_mode='human' needs a display ({e}); use render_mode='rgb_array' "
                    "headless, or set SDL_VIDEODRIVER=dummy"
                ) from e
            pg.display.set_caption(self.title)
            self.clock = pg.time.Clock()
        self.window.blit(pg.surfarray.make_surface(np.transpose(frame, (1, 0, 2))), (0, 0))
        pg.event.pump()
        pg.display.flip()
        if fps:
            self.clock.tick(fps)

    def close(self) -> None:
        """Close the window (if one was opened)."""
        if self.window is not None:
            pg = require_pygame()
            pg.display.quit()
            self.window = None
