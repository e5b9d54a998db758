"""Line of sight from the ego's cameras to an actor, against terrain, buildings and vehicles.

A sight line is the segment from the rig's optical centre (:data:`nmr_env.camera.RIG_MOUNT` on
the ego body) to a point on the actor's box; it is clear when the terrain stays below it (sampled
every :data:`TERRAIN_STEP` metres) and it passes through no building and no other vehicle's box
(a slab test on each oriented box). An actor is *visible* when any of its sample points (its
box's centre at mid height, top, front and rear) has a clear line: the rig sees all around, up
to its far plane, so field of view does not limit it. World frame, metres.
"""

from __future__ import annotations

import numpy as np

from nmr_env.camera import RIG_MOUNT
from nmr_env.snapshot import ActorSnapshot, WorldSnapshot
from nmr_env.terrain import Heightfield

TERRAIN_STEP = 1.0  # [m] between terrain samples along a sight line
TERRAIN_CLEARANCE = 0.05  # [m] a sight line this close above the ground counts as blocked
MAX_RANGE = 100.0  # [m] no actor farther than this is visible (within the rig's far plane)
BODY_CLEARANCE = 0.3  # [m] the gap under a vehicle's box (as nmr_env.world draws it)
BUILDING_SINK = 1.0  # [m] buildings sit this far into the ground (as nmr_env.world draws them)


def eye_position(snap: WorldSnapshot) -> np.ndarray:
    """The rig's optical centre ``(3,)`` in the world [m]."""
    return snap.ego.position + snap.ego.rotation @ np.asarray(RIG_MOUNT, float)


def sample_points(actor: ActorSnapshot) -> np.ndarray:
    """``(4, 3)`` points on the actor's box [m]: centre, top, front and rear at mid height."""
    length, _, height = actor.size
    axis = np.array([np.cos(actor.yaw), np.sin(actor.yaw), 0.0])
    base = np.asarray(actor.position, float)
    mid = base + [0.0, 0.0, 0.55 * height]
    return np.stack([
        mid, base + [0.0, 0.0, 0.95 * height], mid + 0.4 * length * axis, mid - 0.4 * length * axis,
    ])  # fmt: skip


def _buildings(town) -> tuple[list, list, list]:
    """Centres, half sizes and yaws of the town's buildings (fixed: cached per town)."""
    key = (town.seed, town.config)
    if key not in _BUILDINGS:
        centres, halves, yaws = [], [], []
        for b in town.buildings:
            z = float(town.terrain.height(*b.centre)) + b.size[2] / 2 - BUILDING_SINK
            centres.append([*b.centre, z])
            halves.append(np.asarray(b.size, float) / 2)
            yaws.append(b.yaw)
        _BUILDINGS[key] = (centres, halves, yaws)
    return _BUILDINGS[key]


_BUILDINGS: dict = {}


def _boxes(snap: WorldSnapshot, skip: set[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres ``(B, 3)``, half sizes ``(B, 3)`` and yaws ``(B,)`` of the occluding boxes."""
    centres, halves, yaws = (list(x) for x in _buildings(snap.town))
    for a in snap.actors:
        if a.kind != "vehicle" or a.actor_id in skip:
            continue
        length, width, height = a.size
        centres.append(np.asarray(a.position) + [0.0, 0.0, (height + BODY_CLEARANCE) / 2])
        halves.append([length / 2, width / 2, (height - BODY_CLEARANCE) / 2])
        yaws.append(a.yaw)
    if not centres:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    return np.array(centres, float), np.array(halves, float), np.array(yaws, float)


def _to_box(v: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """World vectors ``(..., B, 3)`` in the frames of boxes with yaw cosines/sines ``(B,)``."""
    x, y = v[..., 0], v[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y, v[..., 2]], -1)


def blocked_by_boxes(
    eye: np.ndarray, targets: np.ndarray, centres: np.ndarray, halves: np.ndarray, yaws: np.ndarray
) -> np.ndarray:
    """``(K,)``: whether the segment from ``eye`` to each target passes through any box."""
    if len(centres) == 0:
        return np.zeros(len(targets), bool)
    c, s = np.cos(yaws), np.sin(yaws)
    # into each box's frame: (K, B, 3) start and direction
    rel0 = eye[None] - centres  # (B, 3)
    d = targets[:, None, :] - eye[None, None, :]  # (K, 1, 3)
    o = _to_box(rel0, c, s)[None]  # (1, B, 3)
    u = _to_box(np.broadcast_to(d, (len(targets), len(centres), 3)), c, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-halves - o) / u
        t2 = (halves - o) / u
    lo = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
    hi = np.where(np.isnan(t2), np.inf, np.maximum(t1, t2))
    # a ray parallel to a slab: inside it for every t, or never
    parallel = np.abs(u) < 1e-12
    inside = np.abs(o) <= halves
    lo = np.where(parallel, np.where(inside, -np.inf, np.inf), lo)
    hi = np.where(parallel, np.where(inside, np.inf, -np.inf), hi)
    enter, leave = lo.max(-1), hi.min(-1)
    return np.any((enter <= leave) & (leave > 1e-3) & (enter < 1.0 - 1e-3), axis=1)


def blocked_by_terrain(eye: np.ndarray, targets: np.ndarray, terrain: Heightfield) -> np.ndarray:
    """``(K,)``: whether the ground rises to each sight line anywhere between its ends."""
    out = np.zeros(len(targets), bool)
    for k, t in enumerate(targets):
        length = float(np.linalg.norm(t[:2] - eye[:2]))
        n = int(length / TERRAIN_STEP)
        if n < 2:
            continue
        f = np.linspace(0.0, 1.0, n + 1)[1:-1]
        p = eye[None] + f[:, None] * (t - eye)[None]
        ground = terrain.height(p[:, 0], p[:, 1])
        out[k] = bool(np.any(p[:, 2] < ground + TERRAIN_CLEARANCE))
    return out


def visible(snap: WorldSnapshot, actor: ActorSnapshot) -> bool:
    """Whether a camera of the ego could see ``actor`` now (a clear line to any sample point)."""
    eye = eye_position(snap)
    if np.linalg.norm(np.asarray(actor.position[:2]) - eye[:2]) > MAX_RANGE:
        return False
    targets = sample_points(actor)
    clear = ~blocked_by_terrain(eye, targets, snap.terrain)
    if not clear.any():
        return False
    boxes = _boxes(snap, {actor.actor_id})
    clear &= ~blocked_by_boxes(eye, targets, *boxes)
    return bool(clear.any())
