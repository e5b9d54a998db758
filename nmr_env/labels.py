"""Ground-truth labels of a frame, built from privileged snapshots (``docs/design.md``).

Given the snapshot of a frame and those of the ``H_Z = 4`` label times after it (0.5 s apart),
:class:`Labeller` produces, in the frame's ego frame:

* ``surface_ctrl`` ``(5, 7, 3)``: the least-squares Bézier patch of the road surface;
* ``height`` ``(96, 96)``: ego-frame Z of the terrain at each cell centre;
* ``semantics`` ``(5, 96, 96)`` uint8: class of the surface point at each cell at t = 0..4;
* ``waypoints`` ``(4, 3)``: the ego's positions at t = 1..4;
* ``path`` ``(10, 3)``: the route's lane centre 1..10 m ahead of the ego's projection on it
  (:func:`route_path`; spaced in distance, so it does not shrink when the car slows).

Cells are indexed ``[ix, iy]`` with ego X = −8 + 0.5 (ix + ½), Y = −24 + 0.5 (iy + ½). The surface
point of a cell is where the line through ``(X, Y)`` along the ego Z axis meets the terrain.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from nmr_env import bezier

if TYPE_CHECKING:  # the class map and label times are read by the model, without the world
    from nmr_env.snapshot import ActorSnapshot, WorldSnapshot

#: Semantic classes (index = label value).
CLASSES = ("none", "road", "obstacle", "red_light", "green_light")
NONE, ROAD, OBSTACLE, RED_LIGHT, GREEN_LIGHT = range(5)
H_Z = 4  # future label times
LABEL_DT = 0.5  # [s] between label times
NEWTON_ITERATIONS = 2  # from Z = 0; the residual after two is ~1e-5 m on these terrains
CULL_BLOCK = 8  # cells per side of the blocks used to cull actors in obstacle_mask
#: Classes of the ``light_state`` label: the light governing the ego's lane ahead.
LIGHT_CLASSES = ("none", "green", "yellow", "red")
LIGHT_RANGE = 40.0  # [m] a stop line farther than this ahead of the front bumper is "none"
#: Classes of the ``brake_cause`` label: what the expert brakes or holds for (none: it does not).
BRAKE_CAUSES = ("none", "red_light", "pedestrian", "vehicle")
PATH_POINTS = 10  # points of the ``path`` label
PATH_SPACING = 1.0  # [m] along the route between them (TransFuser++'s path checkpoints)


def light_label(snap: WorldSnapshot) -> tuple[int, float]:
    """``(light_state, light_distance)`` of a frame.

    The class (:data:`LIGHT_CLASSES`) of the light governing the ego's lane within
    :data:`LIGHT_RANGE` and the route distance [m] from the front bumper to its stop line
    (``LIGHT_RANGE`` when none).
    """
    from nmr_env.lights import governing_light

    ahead = governing_light(snap, LIGHT_RANGE)
    if ahead is None:
        return 0, LIGHT_RANGE
    return LIGHT_CLASSES.index(ahead.light.state), float(ahead.distance)


class Labeller:
    """Labels frames; holds the precomputed cell grid and the Bézier fitter."""

    def __init__(self) -> None:
        self.cell_x, self.cell_y = bezier.cell_centres()  # (96, 96) each
        self.fitter = bezier.SurfaceFitter(self.cell_x.ravel(), self.cell_y.ravel())

    def surface_points(self, snap: WorldSnapshot) -> tuple[np.ndarray, np.ndarray]:
        """World plan positions ``(96, 96, 2)`` [m] and ego Z ``(96, 96)`` [m] of the cells."""
        return surface_under(snap, self.cell_x, self.cell_y)

    def label(self, snap: WorldSnapshot, future: list[WorldSnapshot]) -> dict[str, np.ndarray]:
        """Labels of the frame ``snap``, given the snapshots at t = 1..H_Z (``future``)."""
        if len(future) != H_Z:
            raise ValueError(f"future must hold {H_Z} snapshots, got {len(future)}")
        xy, z = self.surface_points(snap)
        ctrl = self.fitter.fit(z.ravel())
        sem = np.empty((H_Z + 1, *z.shape), np.uint8)
        ground, zone = ground_and_zone(snap, xy)
        # Static actors do not move: their cells are computed once for all label times.
        static = obstacle_mask(xy, tuple(a for a in snap.actors if a.kind == "static"))
        for t, s in enumerate([snap, *future]):
            moving = tuple(a for a in s.actors if a.kind != "static")
            sem[t] = classify(ground, zone, s, static | obstacle_mask(xy, moving))
        o, rot = snap.ego.position, snap.ego.rotation
        waypoints = np.stack([rot.T @ (f.ego.position - o) for f in future])
        return {
            "surface_ctrl": ctrl.astype(np.float32),
            "height": z.astype(np.float32),
            "semantics": sem,
            "waypoints": waypoints.astype(np.float32),
        }


def route_path(
    snap: WorldSnapshot, points: int = PATH_POINTS, spacing: float = PATH_SPACING
) -> np.ndarray:
    """The route's lane centre ahead, ``(points, 3)`` [m, ego frame], ``spacing`` apart.

    Point ``k`` (1-based) lies ``k · spacing`` along the route's dense polyline past the ego's
    progress on it (its projection), on the terrain; past the route's end the polyline goes on
    straight along its last heading. Where the ego is off its lane, the path starts back on the
    lane centre: the label says where the car should be, not where it is.
    """
    r = snap.route
    s = snap.route_progress + spacing * np.arange(1, points + 1)
    x = np.interp(s, r.s, r.points[:, 0])
    y = np.interp(s, r.s, r.points[:, 1])
    beyond = s > r.s[-1]
    if beyond.any() and len(r.s) > 1:
        d = r.points[-1] - r.points[-2]
        d = d / max(float(np.linalg.norm(d)), 1e-9)
        x[beyond] += d[0] * (s[beyond] - r.s[-1])
        y[beyond] += d[1] * (s[beyond] - r.s[-1])
    world = np.stack([x, y, snap.terrain.height(x, y)], -1)
    return ((world - snap.ego.position) @ snap.ego.rotation).astype(np.float32)


def ground_and_zone(snap: WorldSnapshot, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ROAD / NONE and the stop zone (approach id + 1, 0: none) at world plan positions ``xy``."""
    from nmr_env.town import GROUND_ROAD

    raster = snap.town.raster
    ground = np.where(raster.ground_at(xy) == GROUND_ROAD, ROAD, NONE).astype(np.uint8)
    return ground, raster.stop_zone_at(xy)


def classify(
    ground: np.ndarray, zone: np.ndarray, snap: WorldSnapshot, obstacle: np.ndarray
) -> np.ndarray:
    """Classes of surface points: ``ground`` (ROAD / NONE), overwritten by the stop zone's light.

    ``zone`` holds each point's stop zone (approach id + 1, 0: none), coloured by ``snap``'s
    light states (yellow and red count as red); ``obstacle`` marks points inside an actor's box.
    The one rule of the class map, shared by the labels and the privileged agent.
    """
    sem = ground.astype(np.uint8, copy=True)
    inside = zone > 0
    if inside.any():
        red = np.array([li.state != "green" for li in snap.lights])
        sem[inside] = np.where(red[zone[inside] - 1], RED_LIGHT, GREEN_LIGHT)
    sem[obstacle] = OBSTACLE
    return sem


def present_classes(snap: WorldSnapshot, points: np.ndarray, ahead: float = 0.0) -> np.ndarray:
    """The true class at ego-frame plan points ``points`` ``(N, 2+)`` [m], now or ``ahead``.

    The surface point under each point (as for the label cells), classified by :func:`classify`
    with the lights of now and the actors now or, with ``ahead`` > 0 [s], where they will be
    holding their velocity (the privileged constant-velocity forecast); ``(N,)`` uint8.
    """
    pts = np.asarray(points, float)
    xy, _ = surface_under(snap, pts[:, 0], pts[:, 1])
    ground, zone = ground_and_zone(snap, xy)
    actors = snap.actors
    if ahead > 0:
        from dataclasses import replace

        actors = tuple(replace(a, position=a.position + ahead * a.velocity) for a in actors)
    return classify(ground, zone, snap, in_boxes(xy, actors))


def in_boxes(xy: np.ndarray, actors: tuple[ActorSnapshot, ...]) -> np.ndarray:
    """Whether each plan position ``xy`` ``(N, 2)`` [m] lies in any actor's box (exact)."""
    if not actors:
        return np.zeros(len(xy), bool)
    centres = np.array([a.position[:2] for a in actors])  # (A, 2)
    yaw = np.array([a.yaw for a in actors])
    half = np.array([a.size[:2] for a in actors]) / 2
    rel = xy[:, None, :] - centres[None]  # (N, A, 2)
    along = rel[..., 0] * np.cos(yaw) + rel[..., 1] * np.sin(yaw)
    across = -rel[..., 0] * np.sin(yaw) + rel[..., 1] * np.cos(yaw)
    return ((np.abs(along) <= half[:, 0]) & (np.abs(across) <= half[:, 1])).any(1)


def surface_under(
    snap: WorldSnapshot, x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Where the ego-Z lines through ego-frame ``(x, y)`` [m] meet the terrain.

    Returns the world plan positions ``(..., 2)`` [m] and the ego-frame Z ``(...)`` [m] of
    those surface points (Newton's method on ``h(p(Z)) - p_z(Z) = 0``).
    """
    o, r = snap.ego.position, snap.ego.rotation
    terrain = snap.terrain
    base = o + x[..., None] * r[:, 0] + y[..., None] * r[:, 1]  # world point at Z = 0
    zc = np.zeros_like(x, dtype=np.float64)
    for _ in range(NEWTON_ITERATIONS):
        p = base + zc[..., None] * r[:, 2]
        h, hx, hy = terrain.height_and_gradient(p[..., 0], p[..., 1])
        f = p[..., 2] - h
        df = r[2, 2] - hx * r[0, 2] - hy * r[1, 2]
        zc = zc - f / df
    p = base + zc[..., None] * r[:, 2]
    return p[..., :2], zc


def obstacle_mask(xy: np.ndarray, actors: tuple[ActorSnapshot, ...]) -> np.ndarray:
    """Cells whose surface point's plan position ``xy`` ``(nx, ny, 2)`` lies in an actor's box.

    Each actor is first culled against a coarse subsample of the cells (every
    :data:`CULL_BLOCK`-th one), then tested exactly on the window of cells near it only.
    """
    mask = np.zeros(xy.shape[:-1], bool)
    if not actors:
        return mask
    b = CULL_BLOCK
    coarse = xy[::b, ::b]  # (mx, my, 2)
    step = float(np.max(np.abs(np.diff(coarse, axis=0)))) if coarse.shape[0] > 1 else 0.0
    centres = np.array([a.position[:2] for a in actors])
    reach = np.array([0.5 * float(np.hypot(a.size[0], a.size[1])) for a in actors])
    cheb = np.abs(coarse[None] - centres[:, None, None]).max(-1)  # (A, mx, my)
    near = cheb <= (reach + 1.5 * step + 1.0)[:, None, None]
    for k in np.nonzero(near.any(axis=(1, 2)))[0]:
        rows = np.nonzero(near[k].any(1))[0]
        cols = np.nonzero(near[k].any(0))[0]
        i0, i1 = max(rows[0] - 1, 0) * b, (rows[-1] + 2) * b
        j0, j1 = max(cols[0] - 1, 0) * b, (cols[-1] + 2) * b
        window = xy[i0:i1, j0:j1]
        inside = in_boxes(window.reshape(-1, 2), (actors[k],))
        mask[i0:i1, j0:j1] |= inside.reshape(window.shape[:-1])
    return mask
