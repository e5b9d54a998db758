"""NMR's predicted road surface put to work: the profile ahead and the sight over its crests.

NMR predicts the road as a Bézier net ``ctrl`` ``(E, F, 3)`` in the ego frame (x forward, y
left, z up from the contact plane [m]; :mod:`nmr_env.bezier`). Along the car's track on it (the
predicted lane centre, then straight on to the patch's far edge at ``X_MAX`` = 40 m) the surface
gives a vertical profile, and on that profile the expert's own blind-crest rule
(:func:`nmr_env.sight.crest_speed_limit`, :mod:`expert.crest`): never faster than a stop within
the sight distance over the crest ahead allows, on the steepest descent within it, and slow
*before* the crest. The expert reads the route's true profile (privileged); NMR reads its own
prediction from the cameras. A planar model has no surface (its road is the car's plane), so it
has no sight limit: this is where the representation decides what the car does.

The profile's heights and grades are relative to the car's body, the only frame the cameras
give: on a descent already under way the grade beyond a crest reads less steep than it is.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from nmr_env import bezier
from nmr_env.sight import crest_speed_limit

#: [m] horizontal spacing of the profile's points along the track.
PROFILE_STEP = 1.0


def track(path: np.ndarray | None) -> np.ndarray:
    """The car's track ``(N, 2)`` [m, ego frame]: from the contact point through ``path``.

    ``path`` ``(P, 2+)`` is the predicted lane centre ahead (``None``: straight ahead); past its
    end the track goes straight on along its last segment, to the patch's far edge
    (``bezier.X_MAX``) or its side. Points are :data:`PROFILE_STEP` apart along the track.
    """
    knots = np.zeros((1, 2))
    if path is not None and len(path):
        knots = np.vstack([knots, np.asarray(path, float)[:, :2]])
    heading = np.array([1.0, 0.0])
    if len(knots) >= 2 and np.linalg.norm(knots[-1] - knots[-2]) > 1e-6:
        heading = (knots[-1] - knots[-2]) / np.linalg.norm(knots[-1] - knots[-2])
    if heading[0] > 1e-3:  # straight on to the far edge (or a side)
        reach = (bezier.X_MAX - knots[-1, 0]) / heading[0]
        if abs(heading[1]) > 1e-6:
            side = bezier.Y_MAX if heading[1] > 0 else bezier.Y_MIN
            reach = min(reach, (side - knots[-1, 1]) / heading[1])
        if reach > 0:
            knots = np.vstack([knots, knots[-1] + reach * heading])
    seg = np.linalg.norm(np.diff(knots, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.arange(0.0, arc[-1] + 1e-9, PROFILE_STEP)
    pts = np.stack([np.interp(at, arc, knots[:, 0]), np.interp(at, arc, knots[:, 1])], 1)
    pts[:, 0] = np.clip(pts[:, 0], bezier.X_MIN, bezier.X_MAX)
    pts[:, 1] = np.clip(pts[:, 1], bezier.Y_MIN, bezier.Y_MAX)
    return pts


def profile(
    ctrl: torch.Tensor | np.ndarray, path: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The surface's vertical profile along the :func:`track`: ``(s, h, grade)``.

    ``ctrl`` is one net ``(E, F, 3)`` (or a batch of one); ``s`` is the horizontal arc length
    along the track [m] from the contact point (as a route's ``s``), ``h`` the surface's height
    above the contact point [m] and ``grade`` [m/m] the slope from each point to the next (0 at
    the last), all in the body's frame.
    """
    net = np.asarray(ctrl.detach().cpu().numpy() if torch.is_tensor(ctrl) else ctrl, float)
    net = net.reshape(net.shape[-3:])
    xy = track(path)
    u, v = bezier.xy_to_uv(xy[:, 0], xy[:, 1])
    pts = bezier.evaluate(net, u, v)
    h = pts[:, 2] - pts[0, 2]
    s = PROFILE_STEP * np.arange(len(xy), dtype=float)
    grade = np.append(np.diff(h) / PROFILE_STEP, 0.0)
    return s, h, grade


def sight_speed_limit(
    ctrl: torch.Tensor | np.ndarray,
    path: np.ndarray | None,
    preview: float,
    step: float,
    decel: float,
) -> float:
    """Highest speed [m/s] that keeps a stop within sight over the predicted crests ahead.

    The expert's rule (:func:`nmr_env.sight.crest_speed_limit`: eye points up to ``preview``
    [m] ahead, ``step`` [m] apart, each reached with ``decel`` [m/s²] of braking) on the
    :func:`profile` of the predicted surface. ``inf`` where the surface hides nothing.
    """
    s, h, grade = profile(ctrl, path)
    if len(s) < 2:
        return math.inf
    return crest_speed_limit(s, h, grade, 0.0, preview, step, decel)
