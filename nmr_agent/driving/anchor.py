"""The plan turned onto the route's next target where the model's path misses it (tight turns).

The route's sparse targets (every 30 m, :func:`nmr_env.route.plan_route`) lie on the lane
centre of the route. The model's path (:mod:`.planner`) is good on straight streets, but in a
tight junction turn (a 6 m radius onto a one-lane street) its first metres follow the car's own
heading, the clone's copy of its motion: pure pursuit on it understeers, the car runs wide,
and the path, following the heading further, lets it end across the oncoming lane, standing
behind a car that waits there at its line (hard protocol, experiments row 108; on by default
since: hard +8.7 ± 3.5 DS on 40 routes).

Where the next target lies between ``anchor_near`` and ``anchor_reach`` [m] of the car, the
plan (waypoints and path, ego frame) is turned rigidly about the car so that it meets the
target: the point where the path (extended straight past its end) crosses the circle through
the target is turned onto it, by at most ``anchor_max_turn`` [rad]. A miss below
``anchor_miss`` [m] (lane keeping's noise) is left alone, and the turn grows linearly up to
twice it. The path checks follow the turned waypoints, so what the car stops for is checked
where it will drive.
"""

from __future__ import annotations

import math

import numpy as np

from nmr_agent.driving.config import DrivingConfig
from nmr_agent.driving.planner import Reshape


def crossing(poly: np.ndarray, radius: float) -> np.ndarray | None:
    """The first point ``(2,)`` where ``poly`` ``(N, 2+)`` [m] from the origin reaches ``radius``.

    The polyline starts at the origin and goes on straight past its last point; ``None`` if it
    never gets that far from the origin (it turns back).
    """
    p = np.vstack([np.zeros(2), np.asarray(poly, float)[:, :2]])
    r = np.linalg.norm(p, axis=1)
    out = np.flatnonzero(r >= radius)
    if len(out):
        k = int(out[0])
        a, b = p[k - 1], p[k]
    else:  # past the end, along the last segment
        a, b = p[-2], p[-1]
    d = b - a
    # |a + t d| = radius, the root beyond a
    qa, qb, qc = float(d @ d), 2.0 * float(a @ d), float(a @ a) - radius * radius
    if qa < 1e-12:
        return None
    disc = qb * qb - 4 * qa * qc
    if disc < 0:
        return None
    t = (-qb + math.sqrt(disc)) / (2 * qa)
    if t < 0:
        return None
    return a + t * d


def anchor_turn(
    path: np.ndarray | None, waypoints: np.ndarray, target: np.ndarray, cfg: DrivingConfig
) -> float:
    """The rotation [rad, + left] that turns the plan onto the route ``target`` (0: none).

    ``path`` ``(P, 3)`` (or, without a path head, the ``waypoints`` ``(H, 3)``) and ``target``
    ``(2+,)`` in the ego frame [m].
    """
    if cfg.anchor_reach <= 0:
        return 0.0
    tx, ty = float(target[0]), float(target[1])
    radius = math.hypot(tx, ty)
    if not cfg.anchor_near <= radius <= cfg.anchor_reach or tx <= 0:
        return 0.0
    point = crossing(path if path is not None else waypoints, radius)
    if point is None:
        return 0.0
    turn = math.atan2(ty, tx) - math.atan2(float(point[1]), float(point[0]))
    turn = (turn + math.pi) % (2 * math.pi) - math.pi
    miss = 2.0 * radius * abs(math.sin(turn / 2))
    share = min(max((miss - cfg.anchor_miss) / cfg.anchor_miss, 0.0), 1.0)
    return float(np.clip(turn * share, -cfg.anchor_max_turn, cfg.anchor_max_turn))


def rotate(points: np.ndarray, angle: float) -> np.ndarray:
    """``points`` ``(N, 2+)`` [m, ego frame] turned by ``angle`` [rad] about the origin."""
    c, s = math.cos(angle), math.sin(angle)
    out = np.array(points, copy=True)
    out[:, 0] = c * points[:, 0] - s * points[:, 1]
    out[:, 1] = s * points[:, 0] + c * points[:, 1]
    return out


def route_anchor(target: np.ndarray, cfg: DrivingConfig) -> Reshape:
    """The planner's reshape (:data:`~nmr_agent.driving.planner.Reshape`) of this step.

    It turns ``(waypoints, path)`` onto the route ``target`` ``(x, y, ...)`` [m, ego frame]
    (:func:`anchor_turn`; unchanged where the plan meets it).
    """

    def reshape(
        waypoints: np.ndarray, path: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        turn = anchor_turn(path, waypoints, target, cfg)
        if turn == 0.0:
            return waypoints, path
        return rotate(waypoints, turn), None if path is None else rotate(path, turn)

    return reshape
