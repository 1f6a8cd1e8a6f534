"""Side-view frames of ACC-v2 and ACCSwitching-v1: both cars on the road and the headway ``T_h v``.

Drawn with :class:`safe_envs.core.render.Canvas` (docs/envs/acc.md, "Rendering"). The camera follows
the ego car, whose front bumper stays at ``EGO_ANCHOR_PX`` from the left edge.
"""

from __future__ import annotations

import numpy as np

from safe_envs.core.render import Canvas

__all__ = ["CAR_LENGTH_M", "FRAME_SCALE", "FRAME_SIZE", "draw_acc"]

FRAME_SIZE = (600, 200)
"""Frame width and height, px."""
FRAME_SCALE = 3.0
"""px per m along the road: the frame shows 200 m, 180 m of it ahead of the ego's front bumper (the
vertical axis is stretched to 12 px per m so the cars are visible)."""
EGO_ANCHOR_PX = 60
CAR_LENGTH_M = 4.5
"""Drawn car length, m (the model is a point mass; the gap ``z`` is measured bumper to bumper)."""

_ROAD = (90, 90, 95)
_ICE = (170, 210, 240)
_EGO = (40, 90, 200)
_LEAD = (200, 50, 50)
_OK = (40, 160, 70)
_BAD = (220, 40, 40)


def draw_acc(
    p: float,
    v: float,
    z: float,
    v_lead: float,
    time_headway: float,
    time_s: float,
    ice_segments: np.ndarray | None = None,
) -> np.ndarray:
    """The frame (``(200, 600, 3)`` ``uint8``) at ego position ``p`` (m), speed ``v`` and gap ``z``.

    Drawn: the road with lane dashes every 10 m (they move with the ego), ice segments (light blue,
    ``(start, end)`` positions in m), the ego (blue) and the lead (red, ``z`` ahead of the ego's front
    bumper), and a bracket from the ego's front bumper of length ``T_h v`` (the headway barrier's
    ``h = z − T_h v``, Ames et al. 2014), green while ``z ≥ T_h v`` and red otherwise. Text: time,
    speeds, gap and headway.
    """
    W, H = FRAME_SIZE
    road_y = 0.0
    cv = Canvas(W, H, FRAME_SCALE, centre=(p, road_y), anchor=(EGO_ANCHOR_PX, 130), scale_y=12.0)
    x_lo = p - EGO_ANCHOR_PX / FRAME_SCALE
    x_hi = x_lo + W / FRAME_SCALE
    _, v_road = cv.px(p, road_y)
    cv.rect_px(0, v_road, W, 40, _ROAD)
    if ice_segments is not None:
        for a, b in np.asarray(ice_segments, dtype=float).reshape(-1, 2):
            if b >= x_lo and a <= x_hi:
                ua, _ = cv.px(max(a, x_lo), 0.0)
                ub, _ = cv.px(min(b, x_hi), 0.0)
                cv.rect_px(ua, v_road, ub - ua, 40, _ICE)
    first = np.floor(x_lo / 10.0) * 10.0
    for k in range(int((x_hi - first) / 10.0) + 1):
        xd = first + 10.0 * k
        ua, _ = cv.px(xd, 0.0)
        cv.rect_px(ua, v_road + 18, 3.0 * FRAME_SCALE, 3, (235, 235, 235))

    car_h = 1.6
    cv.box((p - CAR_LENGTH_M, road_y + car_h / 2 + 0.2), (1.0, 0.0), CAR_LENGTH_M, car_h, _EGO)
    lead_rear = p + z
    if lead_rear <= x_hi:
        cv.box((lead_rear, road_y + car_h / 2 + 0.2), (1.0, 0.0), CAR_LENGTH_M, car_h, _LEAD)

    headway = time_headway * v
    colour = _OK if z >= headway else _BAD
    u_a, v_b = cv.px(p, road_y + 6.0)
    u_b, _ = cv.px(min(p + headway, x_hi), 0.0)
    cv.line_px((u_a, v_b), (u_b, v_b), colour, 3)
    for u in (u_a, u_b):
        cv.line_px((u, v_b - 6), (u, v_b + 6), colour, 2)
    cv.text(f"T_h v = {headway:5.1f} m", u_a + 4, v_b - 22, colour, 18)

    cv.text(
        f"t = {time_s:5.2f} s   v = {v:5.2f} m/s   v_lead = {v_lead:5.2f} m/s   gap z = {z:6.1f} m",
        8,
        8,
    )
    return cv.to_array()
