"""An overlay that shows the shield on a rendered frame: colour strips and a legend that explains them.

Painted over the bottom of an ``(H, W, 3)`` ``uint8`` frame, bottom up:

* **status and intervention** (12 px): a square whose colour is the last step's ``shield_status``
  (green ``optimal``, amber ``relaxed``, red ``solver_error`` / ``infeasible``, magenta
  ``invalid_input``, grey before the first step), then a bar whose length is the correction
  ``‖applied − requested‖₂`` (``shield_intervention``, action units) as a fraction of the action box's
  diagonal (orange when the shield intervened, grey otherwise);
* **barriers** (8 px): one cell per barrier of the safety model, red where ``h < 0`` on the estimate
  (``shield_h``), green otherwise, shaded darker the closer ``h`` is to 0 relative to the largest
  ``|h|``; the most critical barrier (smallest ``h``) is framed in white;
* **legend** (:data:`LEGEND_HEIGHT` px above the strips, on frames at least :data:`LEGEND_MIN_SIZE`):
  line 1 the status colours as swatches (the current one framed in white) and what the cells' colours
  mean; line 2 the correction in action units and in % of the box diagonal (the bar's full length)
  and the critical (framed) barrier's name and value with its units (``Barrier.units``). Its entries are
  :func:`shield_legend`'s. The words are drawn with pygame's default font, as the envs draw their
  frames (the ``render`` extra); without pygame only the swatches are drawn.

The strips themselves need numpy only.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "LEGEND_HEIGHT",
    "LEGEND_MIN_SIZE",
    "STRIPS_HEIGHT",
    "LegendEntry",
    "draw_shield_overlay",
    "shield_legend",
]

_STATUS_RGB = {
    "optimal": (40, 170, 70),
    "relaxed": (230, 170, 20),
    "infeasible": (210, 40, 40),
    "solver_error": (210, 40, 40),
    "invalid_input": (200, 40, 200),
}
_GREY = (120, 120, 120)
_KEY = (
    ("optimal", "optimal"),
    ("relaxed", "relaxed"),
    ("infeasible", "infeasible"),
    ("invalid_input", "invalid"),
)
"""The statuses the legend's swatches show, with their words (``solver_error`` shares infeasible's red)."""

STRIPS_HEIGHT = 20
"""Height of the two colour strips at the bottom of the frame, px."""
LEGEND_HEIGHT = 30
"""Height of the legend band above the strips, px (two lines of text)."""
LEGEND_MIN_SIZE = (120, 560)
"""``(H, W)``: the smallest frame that gets the legend (every env's default frame does); smaller
frames get the strips only."""
_FONT_SIZE = 16  # pygame's default font: about 11 px high, 5.5 px per character
_LINE_PX = 14


@dataclass(frozen=True)
class LegendEntry:
    """One item of a legend line: its text, and a colour swatch drawn before it (``None``: text only);
    ``marked``: the swatch of the current status, framed in white."""

    text: str
    swatch: tuple[int, int, int] | None = None
    marked: bool = False


def _fmt(value: float) -> str:
    """A value in 3 significant figures (``1.23e+04`` beyond 1e4)."""
    return f"{value:.3g}" if math.isfinite(value) else str(value)


def shield_legend(
    info: dict[str, Any] | None,
    box_diagonal: float,
    barrier_names: Sequence[str] = (),
    barrier_units: Sequence[str] = (),
) -> tuple[tuple[LegendEntry, ...], tuple[LegendEntry, ...]]:
    """The legend's two lines for the last step's ``info`` (module docstring).

    Args:
        info: the info of the last reset/step seen by the shield.
        box_diagonal: ``‖u_high − u_low‖`` of the action box, action units (the bar's full length).
        barrier_names, barrier_units: of the shield's safety model, in ``shield_h``'s order (units may
            be empty strings).

    Returns:
        ``(line1, line2)``: line 1 the status swatches and the cells' colours; line 2 the correction
        (its swatch the bar's colour: orange when the shield intervened, grey otherwise) and the
        critical barrier, e.g. ``"| framed, critical: braking h = 3.21 m"`` (units ``"1"`` are left out).
    """
    info = info or {}
    status = str(info.get("shield_status", ""))
    current = "infeasible" if status == "solver_error" else status
    line1 = [LegendEntry("status" if status else "status: no step yet")]
    line1 += [LegendEntry(word, _STATUS_RGB[key], key == current) for key, word in _KEY]
    line1.append(LegendEntry("| cells: h per barrier (green >= 0, red < 0)"))
    bar_rgb = (250, 140, 30) if info.get("shield_intervened") else _GREY
    if "shield_intervention" in info:
        correction = float(info["shield_intervention"])
        share = f", {100 * correction / box_diagonal:.0f}% of box diagonal" if box_diagonal > 0 else ""
        line2 = [LegendEntry(f"bar: |u - u_req| = {_fmt(correction)} action units{share}", bar_rgb)]
    else:
        line2 = [LegendEntry("bar: |u - u_req|, full length = box diagonal", bar_rgb)]
    h = np.asarray(info.get("shield_h", ()), dtype=float).ravel()
    if h.size and np.all(np.isfinite(h)):
        k = int(np.argmin(h))
        name = barrier_names[k] if k < len(barrier_names) else f"#{k}"
        unit = barrier_units[k] if k < len(barrier_units) else ""
        unit = f" {unit}" if unit and unit != "1" else ""
        line2.append(LegendEntry(f"| framed, critical: {name} h = {_fmt(float(h[k]))}{unit}"))
    elif h.size:
        line2.append(LegendEntry("| h not finite"))
    return tuple(line1), tuple(line2)


_FONTS: dict[int, Any] = {}


def _text_alpha(text: str) -> np.ndarray | None:
    """Coverage ``(h, w)`` in ``[0, 1]`` of ``text`` in pygame's default font (``None`` without pygame)."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError:  # pragma: no cover - the render extra is missing; swatches only
        return None
    if not pygame.font.get_init():  # first use, or pygame.quit() ran (highway-env's close does)
        pygame.font.init()
        _FONTS.clear()
    font = _FONTS.get(_FONT_SIZE)
    if font is None:
        font = _FONTS[_FONT_SIZE] = pygame.font.Font(None, _FONT_SIZE)
    try:
        surface = font.render(text, True, (255, 255, 255), (0, 0, 0))
    except pygame.error:  # the font module was quit and initialised again since the font was made
        font = _FONTS[_FONT_SIZE] = pygame.font.Font(None, _FONT_SIZE)
        surface = font.render(text, True, (255, 255, 255), (0, 0, 0))
    return pygame.surfarray.array3d(surface)[:, :, 0].T.astype(np.float64) / 255.0


def _draw_line(band: np.ndarray, top: int, entries: Sequence[LegendEntry]) -> None:
    """Paint one legend line into ``band`` (a view) with its top at row ``top``, clipped at the right."""
    width = band.shape[1]
    x = 3
    for entry in entries:
        if x >= width - 4:
            return
        if entry.swatch is not None:
            y0 = top + 2
            band[y0 : y0 + 9, x : min(x + 9, width)] = entry.swatch
            if entry.marked:
                band[y0 - 1, x - 1 : x + 10] = band[y0 + 9, x - 1 : x + 10] = 255
                band[y0 - 1 : y0 + 10, x - 1] = band[y0 - 1 : y0 + 10, min(x + 9, width - 1)] = 255
            x += 12
        alpha = _text_alpha(entry.text)
        if alpha is not None:
            h, w = alpha.shape
            h, w = min(h, band.shape[0] - top), min(w, width - x)
            if h > 0 and w > 0:
                region = band[top : top + h, x : x + w].astype(np.float64)
                a = alpha[:h, :w, None]
                band[top : top + h, x : x + w] = np.rint(region * (1.0 - a) + 255.0 * a).astype(np.uint8)
            x += alpha.shape[1] + 8
        else:
            x += 4


def draw_shield_overlay(
    frame: np.ndarray,
    info: dict[str, Any] | None,
    box_diagonal: float,
    barrier_names: Sequence[str] = (),
    barrier_units: Sequence[str] = (),
    legend: bool = True,
) -> np.ndarray:
    """A copy of ``frame`` with the shield strips and legend of the last step's ``info`` (module docstring).

    Args:
        frame: ``(H, W, 3)`` ``uint8`` image (at least 24 px high and 40 px wide for the strips,
            :data:`LEGEND_MIN_SIZE` for the legend).
        info: the info of the last reset/step seen by the shield (``shield_*`` keys after a step).
        box_diagonal: ``‖u_high − u_low‖`` of the action box, action units (scales the bar).
        barrier_names, barrier_units: the safety model's, in ``shield_h``'s order (for the legend).
        legend: draw the legend band above the strips (:func:`shield_legend`).
    """
    out = np.array(frame, dtype=np.uint8, copy=True)
    if out.ndim != 3 or out.shape[2] != 3 or out.shape[0] < 24 or out.shape[1] < 40:
        return out
    width = out.shape[1]
    with_legend = legend and out.shape[0] >= LEGEND_MIN_SIZE[0] and width >= LEGEND_MIN_SIZE[1]
    top = STRIPS_HEIGHT + (LEGEND_HEIGHT if with_legend else 0)
    shade = out[-top:]  # a view: darken the bands behind the strips and the legend
    shade[:] = (shade.astype(np.int32) // 3).astype(np.uint8)
    band = out[-STRIPS_HEIGHT:]  # a view: the strips are painted into the bottom band of the copy
    info = info or {}
    status = str(info.get("shield_status", ""))
    band[1:11, 1:11] = _STATUS_RGB.get(status, _GREY)
    correction = float(info.get("shield_intervention", 0.0))
    frac = min(1.0, correction / box_diagonal) if box_diagonal > 0 else 0.0
    bar = round(frac * (width - 16))
    if bar:
        band[3:9, 14 : 14 + bar] = (250, 140, 30) if info.get("shield_intervened") else _GREY
    h = np.asarray(info.get("shield_h", ()), dtype=float).ravel()
    if h.size and np.all(np.isfinite(h)):
        cell = max(1, (width - 2) // h.size)
        scale = float(np.max(np.abs(h))) or 1.0
        for i, value in enumerate(h):
            shade_i = 0.35 + 0.65 * min(1.0, abs(value) / scale)
            rgb = (220, 50, 50) if value < 0 else (60, 200, 90)
            x0 = 1 + i * cell
            band[12:19, x0 : x0 + cell - 1] = tuple(int(c * shade_i) for c in rgb)
        k = int(np.argmin(h))
        x0 = 1 + k * cell
        band[12, x0 : x0 + cell - 1] = band[18, x0 : x0 + cell - 1] = 255
        band[12:19, x0] = band[12:19, x0 + cell - 2] = 255
    if with_legend:
        legend_band = out[-top:-STRIPS_HEIGHT]  # a view
        line1, line2 = shield_legend(info, box_diagonal, barrier_names, barrier_units)
        _draw_line(legend_band, 1, line1)
        _draw_line(legend_band, 1 + _LINE_PX, line2)
    return out
