"""The query points of one closed-loop agent step (ego frame [m]).

* **waypoint priors**: for each future time ``t = 1..H_z``, a ``3 × 3`` grid spaced
  :data:`PRIOR_SPACING` around the position the ego would reach holding its speed; the model's
  offsets from these points, averaged, give the waypoint of time ``t``;
* **path priors** (:func:`path_queries`, models with a path head): one point ``(k·Δ, 0)``
  at ``t = 0`` for each path point of the ``path`` label; the model's path offsets from them
  give the route's lane centre ahead;
* **path checks** (:func:`path_checks`): points across the car's body along its *planned*
  trajectory (the waypoints, extended straight ahead to a minimum reach), each queried at the
  label time the car will be there (t = 0..H_z) for obstacles, and at t = 0 for the stop zones
  of red lights (they do not move); as InterFuser's safety controller and NEAT check the plan.

For NMR the points are lifted onto the predicted surface (their ``z``); the planar model ignores
``z``.
"""

from __future__ import annotations

import numpy as np
import torch

from nmr_agent.driving.config import DEFAULT, DrivingConfig
from nmr_env import bezier
from nmr_env.labels import LABEL_DT, PATH_POINTS, PATH_SPACING

#: The waypoint priors' grid (the model's query contract, fixed by training).
PRIOR_SPACING = 2.0  # [m]
MIN_PRIOR_SPEED = 2.0  # priors assume at least this speed [m/s]


def stopping_reach(speed: float, margin: float, cfg: DrivingConfig = DEFAULT) -> float:
    """Arc length [m] from the contact point within which a hazard must be seen at ``speed``.

    The front bumper's distance to stop at ``cfg.stop_decel``, plus ``margin`` [m].
    """
    return cfg.front + speed * speed / (2 * cfg.stop_decel) + margin


def waypoint_queries(speed: float, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The waypoint priors ``(points (9·H, 3), t (9·H,))`` for an ego at ``speed`` [m/s].

    ``z`` is 0 (lift with :func:`lift_to_surface`); nine points per label time 1..H.
    """
    v = max(speed, MIN_PRIOR_SPEED)
    d = torch.tensor([-PRIOR_SPACING, 0.0, PRIOR_SPACING])
    gx, gy = torch.meshgrid(d, d, indexing="ij")
    pts, ts = [], []
    for t in range(1, horizon + 1):
        x = v * LABEL_DT * t + gx.reshape(-1)
        pts.append(torch.stack([x, gy.reshape(-1), torch.zeros(9)], -1))
        ts.append(torch.full((9,), t))
    return torch.cat(pts), torch.cat(ts).long()


def path_queries() -> tuple[torch.Tensor, torch.Tensor]:
    """The path priors ``(points (P, 3), t (P,))``: ``(k·Δ, 0, 0)`` for ``k = 1..P``, at t = 0.

    ``P`` = :data:`~nmr_env.labels.PATH_POINTS`, ``Δ`` = :data:`~nmr_env.labels.PATH_SPACING`
    [m]; ``z`` is 0 (lift with :func:`lift_to_surface`). The same points in training and in the
    agent: each prior is the slot of one path point.
    """
    x = PATH_SPACING * torch.arange(1, PATH_POINTS + 1, dtype=torch.float32)
    points = torch.stack([x, torch.zeros_like(x), torch.zeros_like(x)], -1)
    return points, torch.zeros(PATH_POINTS, dtype=torch.long)


def path_checks(
    waypoints: np.ndarray,
    speed: float,
    horizon: int,
    lights: bool = True,
    cfg: DrivingConfig = DEFAULT,
) -> dict[str, np.ndarray]:
    """Path-check points along the planned trajectory ``waypoints`` ``(H, 2+)`` [m].

    The path is the polyline from the contact point through the waypoints, extended straight
    along its last direction (ahead, for a plan that stands still) as far as needed. ``light``
    rows (with ``lights``; a model with decision heads reads its light from the light head)
    sample it every :data:`LIGHT_STEP` metres at t = 0 (stop zones) within the stopping
    reach plus :data:`RED_MARGIN`; obstacle rows every :data:`OBSTACLE_STEP` metres, at the label
    time the plan reaches each sample, within the stopping reach plus :data:`OBSTACLE_MARGIN`
    (at least :data:`CHECK_MIN_REACH`).

    Returns ``points`` ``(Q, 3)`` (``z`` = 0), ``t`` ``(Q,)``, ``arc`` ``(Q,)`` [m along the path]
    and ``light`` ``(Q,)`` bool.
    """
    wp = np.asarray(waypoints, float)[:, :2]
    poly = np.vstack([np.zeros(2), wp])
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-3])  # drop standing-still repeats
    poly, times = poly[keep], (LABEL_DT * np.arange(len(wp) + 1))[keep]
    direction = poly[-1] - poly[-2] if len(poly) > 1 else np.array([1.0, 0.0])
    direction = direction / max(np.linalg.norm(direction), 1e-9)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    light_reach = stopping_reach(speed, cfg.red_margin, cfg)
    obstacle_reach = max(cfg.check_min_reach, stopping_reach(speed, cfg.obstacle_margin, cfg))
    reach = max(light_reach, obstacle_reach)
    if arc[-1] < reach:
        poly = np.vstack([poly, poly[-1] + direction * (reach - arc[-1])])
        arc = np.append(arc, reach)
        times = np.append(times, times[-1])  # past the plan: its last label time
    rows = []
    sets = (
        (True, cfg.light_step, cfg.light_across, light_reach),
        (False, cfg.obstacle_step, cfg.obstacle_across, obstacle_reach),
    )
    for light, step, across, upto in sets if lights else sets[1:]:
        s = np.arange(step, upto + 1e-6, step)
        t = np.clip(np.round(np.interp(s, arc, times) / LABEL_DT), 0, horizon).astype(np.int64)
        a = np.asarray(across)
        pts = np.stack([along(poly, s, x, arc) for x in a], 1).reshape(-1, 2)  # s-major
        n = len(pts)
        rows.append({
            "points": np.c_[pts, np.zeros(n)],
            "t": np.zeros(n, np.int64) if light else np.repeat(t, len(a)),
            "arc": np.repeat(s, len(a)),
            "light": np.full(n, light),
        })  # fmt: skip
    return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}


def along(
    poly: np.ndarray,
    s: np.ndarray,
    lateral: np.ndarray | float = 0.0,
    arc: np.ndarray | None = None,
) -> np.ndarray:
    """Points at arcs ``s`` [m] of the polyline ``poly`` ``(N, 2+)``, ``lateral`` [m] to its left.

    ``(len(s), poly's columns)``: every column interpolated, ``(x, y)`` moved along the normal
    of the segment each arc falls on (``lateral`` per point or one for all). ``arc``: the
    vertices' arcs, if known (else from the segments' lengths).
    """
    if arc is None:
        seg = np.linalg.norm(np.diff(poly[:, :2], axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.asarray(s, float)
    pts = np.stack([np.interp(s, arc, poly[:, k]) for k in range(poly.shape[1])], -1)
    i = np.clip(np.searchsorted(arc, s) - 1, 0, len(poly) - 2)
    d = poly[i + 1, :2] - poly[i, :2]
    normal = np.stack([-d[:, 1], d[:, 0]], -1)
    normal /= np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None]
    pts[:, :2] += np.asarray(lateral, float)[..., None] * normal
    return pts


def first_dense(arcs: np.ndarray, window: float, need: int) -> float | None:
    """The first arc [m] from which ``need`` of ``arcs`` fall within ``window``, else ``None``.

    One stray occupied sample is noise; ``need`` within ``window`` of path is an obstacle.
    """
    if len(arcs) == 0:
        return None
    a = np.sort(np.asarray(arcs, float))
    dense = np.searchsorted(a, a + window, side="right") - np.arange(len(a))
    first = np.flatnonzero(dense >= need)
    return float(a[first[0]]) if len(first) else None


def cell_points(stride: int = 1) -> torch.Tensor:
    """Every ``stride``-th cell centre of the region on the ego plane, ``(1, Q, 3)`` [m].

    Row-major over the ``(GRID_X, GRID_Y)`` grid, ``cell_centres()[::stride, ::stride]``,
    at ``z = 0``.
    """
    cx, cy = bezier.cell_centres()
    cx, cy = cx[::stride, ::stride], cy[::stride, ::stride]
    return torch.tensor(
        np.stack([cx.ravel(), cy.ravel(), np.zeros(cx.size)], -1), dtype=torch.float32
    )[None]


def lift_to_surface(points: torch.Tensor, ctrl: torch.Tensor) -> torch.Tensor:
    """``points`` ``(B, Q, 3)`` with ``z`` replaced by the surface's height at their ``(x, y)``.

    Uses the regular-net parameters of ``(x, y)``, exact for the labels' nets and a close
    approximation for predicted ones.
    """
    u, v = bezier.xy_to_uv(points[..., 0], points[..., 1])
    s = bezier.evaluate(ctrl, u.clamp(0, 1), v.clamp(0, 1))
    return torch.cat([points[..., :2], s[..., 2:3]], -1)
