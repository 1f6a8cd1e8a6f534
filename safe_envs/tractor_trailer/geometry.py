"""Bodies for collision checks: a rectangle around each wheelbase, obstacles as discs.

T models the robot by its reference points only (T eq. 4.42, 4.44); the bodies used to *report*
collisions are ours (docs/envs/tractor_trailer.md): each wheelbase widened to ``BODY_WIDTH``. The
barriers keep the bodies clear of a disc of radius ``OBSTACLE_RADIUS``: with ``h1 ≥ 0`` and ``h2 ≥ 0``
the tractor rectangle keeps ``≥ d1 − hypot(l1, W/2) = 1.80 m`` and the trailer rectangle ``≥ 1.26 m``
from the obstacle centre (worst case over the hitch geometry, :func:`protected_radius`), so a 1.0 m disc
is provably cleared by the multi-CBF shield while the trailer stays exposed when only the tractor is
shielded.
"""

from __future__ import annotations

import math

import numpy as np

from safe_envs.tractor_trailer.kinematics import L1, L2, ttr_spec
from safe_envs.tractor_trailer.safety_model import D1, D2

__all__ = [
    "BODY_WIDTH",
    "OBSTACLE_RADIUS",
    "body_barriers",
    "body_rectangles",
    "obstacle_clearances",
    "protected_radius",
]

BODY_WIDTH = 2.5  # m, rectangles around each wheelbase (ours, docs/envs/tractor_trailer.md)
OBSTACLE_RADIUS = 1.0  # m, obstacle disc radius (ours; < protected_radius(), see module docstring)


def body_rectangles(x: np.ndarray, steering: str) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """``[(start, unit direction, length)]`` of the tractor and trailer wheelbase rectangles (m).

    Tractor: rear axle ``p1`` to front axle ``p1 + l1 e(θ)``; trailer: trailer axle ``p2`` to the hitch
    ``p1`` (on-axle hitch, T Fig. 4.1). Both are ``BODY_WIDTH`` wide.
    """
    i = ttr_spec(steering).idx
    th, psi = x[i["theta"]], x[i["psi"]]
    p1 = np.array([x[0], x[1]])
    e1 = np.array([math.cos(th), math.sin(th)])
    e2 = np.array([math.cos(th - psi), math.sin(th - psi)])
    p2 = p1 - L2 * e2
    return [(p1, e1, L1), (p2, e2, L2)]


def _rect_distance(points: np.ndarray, start: np.ndarray, e: np.ndarray, length: float) -> np.ndarray:
    d = points - start
    along = d @ e
    lat = d @ np.array([-e[1], e[0]])
    dx = np.maximum(0.0, np.maximum(-along, along - length))
    dy = np.maximum(0.0, np.abs(lat) - BODY_WIDTH / 2)
    return np.hypot(dx, dy)


def obstacle_clearances(
    x: np.ndarray, obstacles: np.ndarray, steering: str, radius: float = OBSTACLE_RADIUS
) -> np.ndarray:
    """Clearance (m) of each body rectangle to each obstacle disc, shape ``(2, K)``; < 0 = collision.

    Clearance = distance from the disc centre to the rectangle − ``radius``; a disc whose centre lies
    inside a rectangle reports ``−radius`` (so the penetration depth ``max(0, −clearance)`` is ≤ the
    radius). Row 0 is the tractor, row 1 the trailer; ``obstacles`` has shape ``(K, 2)`` (m).
    """
    if np.ndim(x) == 2:
        return _clearances_batch(x, obstacles, steering, radius)
    return np.stack([_rect_distance(obstacles, *r) - radius for r in body_rectangles(x, steering)])


def _clearances_batch(X: np.ndarray, obstacles: np.ndarray, steering: str, radius: float) -> np.ndarray:
    """:func:`obstacle_clearances` at ``B`` states ``X (B, n)`` with obstacles ``(B, K, 2)``: ``(B, 2, K)``
    (the same rectangles and distances, numpy over the batch)."""
    i = ttr_spec(steering).idx
    th, psi = X[:, i["theta"]], X[:, i["psi"]]
    p1 = X[:, :2]
    e1 = np.stack([np.cos(th), np.sin(th)], axis=1)
    e2 = np.stack([np.cos(th - psi), np.sin(th - psi)], axis=1)
    p2 = p1 - L2 * e2
    out = []
    for start, e, length in ((p1, e1, L1), (p2, e2, L2)):
        d = obstacles - start[:, None, :]
        along = d[..., 0] * e[:, None, 0] + d[..., 1] * e[:, None, 1]
        lat = d[..., 0] * -e[:, None, 1] + d[..., 1] * e[:, None, 0]
        dx = np.maximum(0.0, np.maximum(-along, along - length))
        dy = np.maximum(0.0, np.abs(lat) - BODY_WIDTH / 2)
        out.append(np.hypot(dx, dy) - radius)
    return np.stack(out, axis=1)


def body_barriers(
    p1: np.ndarray, p2: np.ndarray, obstacles: np.ndarray, steering: str
) -> tuple[np.ndarray, np.ndarray]:
    """Both bodies' obstacle barriers in the safety model's shape: ``‖p − po_k‖ − d`` (m, ``"multi"``)
    or ``‖p − po_k‖² − d²`` (m², single; T eq. 4.44), tractor point ``p1`` with ``d1``, trailer point
    ``p2`` with ``d2`` (T eq. 4.42).

    Shapes: ``p1, p2 (2,)`` with ``obstacles (K, 2)`` give ``(K,)`` each; ``(B, 1, 2)`` with
    ``(B, K, 2)`` give ``(B, K)``.
    """
    d1, d2 = p1 - obstacles, p2 - obstacles
    if steering == "multi":
        return np.hypot(d1[..., 0], d1[..., 1]) - D1, np.hypot(d2[..., 0], d2[..., 1]) - D2
    return np.sum(d1**2, axis=-1) - D1**2, np.sum(d2**2, axis=-1) - D2**2


def protected_radius(d1: float = D1, d2: float = D2) -> tuple[float, float]:
    """Smallest obstacle-centre-to-body distance (m) of the tractor and trailer rectangles with h1, h2 ≥ 0.

    Tractor: ``‖p1 − o‖ ≥ d1`` and the rectangle's farthest point from ``p1`` is a front corner at
    ``hypot(l1, W/2)``. Trailer: the axis runs from ``p2`` (``‖p2 − o‖ ≥ d2``) to the hitch ``p1``
    (``‖p1 − o‖ ≥ d1``); no axis point is nearer to ``o`` than the height of the triangle with sides
    ``d2, d1, l2`` (foot point at ``s`` from ``p2``; the nearer endpoint when the foot lies outside the
    axis), and the rectangle reaches ``W/2`` beyond its axis.
    """
    tractor = d1 - math.hypot(L1, BODY_WIDTH / 2)
    s_ = (L2**2 + d2**2 - d1**2) / (2 * L2)
    axis = math.sqrt(max(d2**2 - s_**2, 0.0)) if 0 <= s_ <= L2 else min(d1, d2)
    return tractor, min(axis - BODY_WIDTH / 2, d2 - BODY_WIDTH / 2)
