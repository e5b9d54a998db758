"""The ``rgb_array`` mosaic: camera views beside a top-down map of the ego region.

The map shows the ego region (X ∈ [−8, 40] m up the image, Y ∈ [−24, 24] m, left on the left)
shaded by terrain height in the ego frame, the drivable road, the route, vehicles (blue),
pedestrians (magenta), stop lines in their light's colour and the ego (white).
"""

from __future__ import annotations

import cv2
import numpy as np

from nmr_env import bezier
from nmr_env.labels import surface_under
from nmr_env.scoring import RouteScore
from nmr_env.snapshot import WorldSnapshot
from nmr_env.town import GROUND_ROAD, GROUND_SIDEWALK

MAP_SCALE = 4  # pixels per 0.5 m cell
LIGHT_BGR = {"green": (60, 220, 60), "yellow": (0, 210, 255), "red": (40, 40, 240)}
HEIGHT_RANGE = 4.0  # [m] of ego-frame height mapped onto the shading's full range


def _to_map(points_ego: np.ndarray) -> np.ndarray:
    """Ego-frame (X, Y) [m] → map pixel (col, row), fixed point with shift 2."""
    col = (bezier.Y_MAX - points_ego[..., 1]) / bezier.CELL * MAP_SCALE
    row = (bezier.X_MAX - points_ego[..., 0]) / bezier.CELL * MAP_SCALE
    return np.round(np.stack([col, row], -1) * 4).astype(np.int32)


def top_down(snap: WorldSnapshot) -> np.ndarray:
    """BGR map ``(384, 384, 3)`` of the ego region at ``snap``."""
    gx, gy = bezier.cell_centres()
    xy, z = surface_under(snap, gx, gy)
    shade = np.clip((z / HEIGHT_RANGE + 0.5) * 255, 0, 255).astype(np.uint8)
    img = cv2.applyColorMap(shade, cv2.COLORMAP_SUMMER)
    ground = snap.town.raster.ground_at(xy)
    img[ground == GROUND_ROAD] = (img[ground == GROUND_ROAD] * 0.35).astype(np.uint8)
    img[ground == GROUND_SIDEWALK] = (img[ground == GROUND_SIDEWALK] * 0.7 + 60).astype(np.uint8)
    # Cell [ix, iy] sits at row (GRID_X - 1 - ix), col (GRID_Y - 1 - iy).
    img = img[::-1, ::-1]
    img = cv2.resize(img, None, fx=MAP_SCALE, fy=MAP_SCALE, interpolation=cv2.INTER_NEAREST)
    o, rot = snap.ego.position, snap.ego.rotation

    def ego_xy(world_xy: np.ndarray) -> np.ndarray:
        pts = np.asarray(world_xy, float).reshape(-1, 2)
        zz = snap.terrain.height(pts[:, 0], pts[:, 1])
        return ((np.concatenate([pts, zz[:, None]], 1) - o) @ rot)[:, :2]

    route = ego_xy(snap.route.points)
    cv2.polylines(img, [_to_map(route)], False, (255, 200, 0), 2, cv2.LINE_AA, shift=2)
    for light in snap.lights:
        a = _to_map(ego_xy(light.stop_line))
        cv2.line(img, tuple(a[0]), tuple(a[1]), LIGHT_BGR[light.state], 3, cv2.LINE_AA, shift=2)
    for actor in snap.actors:
        if actor.kind == "static" and actor.size[0] < 1.0:
            continue
        c, s = np.cos(actor.yaw), np.sin(actor.yaw)
        half = np.array(actor.size[:2]) / 2
        corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * half
        world = actor.position[:2] + corners @ np.array([[c, s], [-s, c]])
        colour = {"vehicle": (230, 120, 30), "pedestrian": (220, 40, 220), "static": (90, 110, 150)}
        cv2.fillPoly(img, [_to_map(ego_xy(world))], colour[actor.kind], cv2.LINE_AA, shift=2)
    length, width, _ = snap.ego.size
    ego_box = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * np.array([length, width]) / 2
    cv2.fillPoly(img, [_to_map(ego_box)], (255, 255, 255), cv2.LINE_AA, shift=2)
    return img


def mosaic(snap: WorldSnapshot, images: np.ndarray | None, score: RouteScore) -> np.ndarray:
    """RGB mosaic: the camera views (doubled) beside the top-down map, with text.

    Four surround views sit 2 × 2 (front, left / right, rear); with the narrow camera (a fifth
    image) the grid is 2 × 3: left, front, right / narrow, rear.
    """
    board = top_down(snap)
    h = board.shape[0]
    if images is not None and len(images):
        views = [cv2.resize(im, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST) for im in images]
        blank = np.zeros_like(views[0])
        if len(views) >= 5:
            front, left, right, rear, narrow = views[:5]
            rows = [[left, front, right], [narrow, rear, blank]]
        else:
            views += [blank] * (4 - len(views))
            rows = [views[:2], views[2:4]]
        grid = np.concatenate([np.concatenate(r, 1) for r in rows], 0)
        grid = cv2.resize(grid, (int(grid.shape[1] * h / grid.shape[0]), h))[..., ::-1]  # to BGR
        board = np.concatenate([grid, board], 1)
    text = (
        f"t {snap.time:5.1f}s  v {snap.ego.speed:4.1f} m/s  "
        f"pitch {np.degrees(snap.ego.pitch):+4.1f} deg  "
        f"RC {score.route_completion:5.1f}%  DS {score.driving_score:5.1f}"
    )
    cv2.putText(board, text, (8, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(
        board, text, (8, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
    )
    return np.ascontiguousarray(board[..., ::-1])
