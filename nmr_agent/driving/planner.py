"""From model outputs to waypoints and path checks (shared by ``nmr eval`` and the agent).

Waypoints: for every time ``t``, the model's offsets from the prior points of
:func:`nmr_agent.driving.queries.waypoint_queries` are added to the points and averaged. For NMR the
sum is taken in arc-length coordinates on the *predicted* surface (quadrature, :func:`arc_to_uv`
inverts it) and the waypoint is the surface point there; for the planar model in ``(x, y)`` on
the ego plane (``z = 0``). With a path head the path priors
(:func:`nmr_agent.driving.queries.path_queries`) join the waypoint priors in the same query, and
their path offsets give the path the same way (one point per prior).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from nmr_agent.driving.config import DEFAULT, DrivingConfig
from nmr_agent.driving.queries import (
    lift_to_surface,
    path_checks,
    path_queries,
    waypoint_queries,
)
from nmr_env import bezier

#: What each of the planner's queries reads of the heads (last iteration only).
_GOAL_HEADS = frozenset({"offsets", "path_offsets"})
_CHECK_HEADS = frozenset({"logits"})
ARC_NEWTON = 2  # arc-length inversion iterations (6 m random relief: 8e-7 in (u, v) from 10)


def arc_to_uv(ctrl: torch.Tensor, s: torch.Tensor, iterations: int = ARC_NEWTON) -> torch.Tensor:
    """``(u, v)`` ``(B, Q, 2)`` whose arc-length coordinates on ``ctrl`` are ``s`` ``(B, Q, 2)``.

    Newton on the two (nearly decoupled) equations, with ``∂s_u/∂u = |S_u|`` and
    ``∂s_v/∂v = |S_v|``; clamped to the patch.
    """
    u = (bezier.U_EGO + s[..., 0] / (bezier.Y_MAX - bezier.Y_MIN)).clamp(0, 1)
    v = (bezier.V_EGO + s[..., 1] / (bezier.X_MAX - bezier.X_MIN)).clamp(0, 1)
    for _ in range(iterations):
        su, sv = bezier.arc_lengths(ctrl, u, v)
        du, dv = bezier.partials(ctrl, u, v)
        u = (u + (s[..., 0] - su) / du.norm(dim=-1).clamp_min(1e-3)).clamp(0, 1)
        v = (v + (s[..., 1] - sv) / dv.norm(dim=-1).clamp_min(1e-3)).clamp(0, 1)
    return torch.stack([u, v], -1)


def _goals(model, enc: dict, points: torch.Tensor, out: dict, nw: int) -> torch.Tensor:
    """The waypoints then the path points ``(B, H_z + P, 3)`` [m] from the priors' offsets.

    ``points`` are the priors as queried (the first ``nw`` the waypoint priors, nine per label
    time), ``out`` the query's outputs. NMR adds the offsets in arc-length coordinates on its
    surface; planar on the ego plane.
    """
    mc = model.cfg
    b = points.shape[0]
    offsets = out["offsets"][-1][:, :nw].reshape(b, mc.horizon, 9, 2)
    path_off = out["path_offsets"][-1][:, nw:] if mc.path_head else None
    if model.kind == "nmr":
        ctrl = enc["ctrl"]
        uv = out["uv"]
        s_prior = torch.stack(bezier.arc_lengths(ctrl, uv[..., 0], uv[..., 1]), -1)
        s_goal = (s_prior[:, :nw].reshape(b, mc.horizon, 9, 2) + offsets).mean(2)
        if path_off is not None:
            s_goal = torch.cat([s_goal, s_prior[:, nw:] + path_off], 1)
        uv_goal = arc_to_uv(ctrl, s_goal)
        return bezier.evaluate(ctrl, uv_goal[..., 0], uv_goal[..., 1])
    xy = (points[:, :nw].reshape(b, mc.horizon, 9, 3)[..., :2] + offsets).mean(2)
    if path_off is not None:
        xy = torch.cat([xy, points[:, nw:, :2] + path_off], 1)
    return torch.cat([xy, torch.zeros_like(xy[..., :1])], -1)


#: ``reshape(waypoints (H, 3), path (P, 3) or None) -> (waypoints, path)`` [m, ego frame].
Reshape = Callable[[np.ndarray, np.ndarray | None], tuple[np.ndarray, np.ndarray | None]]


@torch.no_grad()
def plan(
    model,
    enc: dict,
    target: torch.Tensor,
    speed: float,
    cfg: DrivingConfig = DEFAULT,
    reshape: Reshape | None = None,
) -> dict:
    """Waypoints ``(B, H_z, 3)`` [m] and the path checks' classes for one encoded frame.

    Two queries: the waypoint priors give the waypoints; the path checks
    (:func:`nmr_agent.driving.queries.path_checks`) then follow the planned trajectory of the
    first sample (obstacle rows only for a model with decision heads: its light head, not the
    stop zones, decides the light). Returns ``waypoints``, ``check_points`` ``(B, Qc, 3)``,
    ``check_t``, ``check_arc`` [m], ``check_light`` ``(Qc,)``, ``check_classes`` ``(B, Qc)``
    (the last iteration's argmax), for NMR the surface ``ctrl``, and with a path head the
    ``path`` ``(B, P, 3)`` [m] (the path priors moved by their path offsets; on the predicted
    surface for NMR). ``cfg`` sets the path checks. ``reshape`` (a batch of one) replaces the
    predicted waypoints and path before the checks follow them (a pass,
    :meth:`nmr_agent.driving.overtake.Overtake.reshape`).
    """
    mc = model.cfg
    points, t = waypoint_queries(speed, mc.horizon)
    nw = len(points)
    if mc.path_head:  # the path priors ride along with the waypoint priors
        p_points, p_t = path_queries()
        points, t = torch.cat([points, p_points]), torch.cat([t, p_t])
    b = target.shape[0]
    points = points[None].expand(b, -1, -1)
    t = t[None].expand(b, -1)
    if model.kind == "nmr":
        points = lift_to_surface(points, enc["ctrl"])
    out = model.query(enc, target, points, t, heads=_GOAL_HEADS)
    goals = _goals(model, enc, points, out, nw)
    waypoints = goals[:, : mc.horizon]
    path = goals[:, mc.horizon :] if mc.path_head else None
    if reshape is not None:
        wp, p = reshape(waypoints[0].numpy(), None if path is None else path[0].numpy())
        waypoints = torch.from_numpy(np.asarray(wp)).to(goals.dtype)[None]
        path = None if p is None else torch.from_numpy(np.asarray(p)).to(goals.dtype)[None]
    checks = path_checks(waypoints[0].numpy(), speed, mc.horizon, not mc.decision_heads, cfg)
    c_pts = torch.from_numpy(checks["points"]).to(points.dtype)[None].expand(b, -1, -1)
    c_t = torch.from_numpy(checks["t"])[None].expand(b, -1)
    if model.kind == "nmr":
        c_pts = lift_to_surface(c_pts, enc["ctrl"])
    c_out = model.query(enc, target, c_pts, c_t, heads=_CHECK_HEADS)
    result = {
        "waypoints": waypoints,
        "check_points": c_pts,
        "check_t": checks["t"],
        "check_arc": checks["arc"],
        "check_light": checks["light"],
        "check_classes": c_out["logits"][-1].argmax(-1),
    }
    if model.kind == "nmr":
        result["ctrl"] = enc["ctrl"]
    if path is not None:
        result["path"] = path
    return result
