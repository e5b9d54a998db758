"""The query points of one closed-loop agent step (ego frame [m]).

* **waypoint priors**: for each future time ``t = 1..H_z``, a ``3 × 3`` grid spaced
  :data:`PRIOR_SPACING` around the position the ego would reach holding its speed; the model's
  offsets from these points, averaged, give the waypoint of time ``t``;
* **path checks**: points along the ego's corridor ahead at ``t = 0``, whose predicted classes
  say whether a red light or an obstacle is on the path.

For NMR the points are lifted onto the predicted surface (their ``z``); the planar model ignores
``z``.
"""

from __future__ import annotations

import numpy as np
import torch

from nmr_env import bezier
from nmr_env.labels import LABEL_DT

PRIOR_SPACING = 2.0  # [m]
MIN_PRIOR_SPEED = 2.0  # priors assume at least this speed [m/s]
CHECK_X = tuple(1.0 + 2.0 * k for k in range(16))  # [m] ahead of the ego contact point
CHECK_Y = (-1.0, 0.0, 1.0)  # [m] across the corridor


def agent_queries(speed: float, horizon: int) -> tuple[torch.Tensor, torch.Tensor, int]:
    """``(points (Q, 3), t (Q,), n_waypoint_queries)`` for an ego at ``speed`` [m/s].

    The first ``n_waypoint_queries`` are the waypoint priors (9 per time), the rest the path
    checks; ``z`` is 0 (lift with :func:`lift_to_surface`).
    """
    v = max(speed, MIN_PRIOR_SPEED)
    d = torch.tensor([-PRIOR_SPACING, 0.0, PRIOR_SPACING])
    gx, gy = torch.meshgrid(d, d, indexing="ij")
    pts, ts = [], []
    for t in range(1, horizon + 1):
        x = v * LABEL_DT * t + gx.reshape(-1)
        pts.append(torch.stack([x, gy.reshape(-1), torch.zeros(9)], -1))
        ts.append(torch.full((9,), t))
    n_way = 9 * horizon
    cx, cy = torch.meshgrid(torch.tensor(CHECK_X), torch.tensor(CHECK_Y), indexing="ij")
    pts.append(torch.stack([cx.reshape(-1), cy.reshape(-1), torch.zeros(cx.numel())], -1))
    ts.append(torch.zeros(cx.numel(), dtype=torch.long))
    return torch.cat(pts), torch.cat(ts).long(), n_way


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
