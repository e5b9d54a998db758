"""A town's ground: the semantic raster (road, sidewalk, stop zones) and the drawn texture.

Both are drawn from one :class:`RoadLayout` (junctions, roads, lanes): the raster at
:data:`RASTER_RESOLUTION` is what the labels and the scoring read; :func:`draw_ground` paints
the texture the cameras see.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from highway_env.road.road import RoadNetwork

from nmr_env.lanes import offset_polyline
from nmr_env.road_network import LANE_WIDTH, SIDEWALK_WIDTH, Approach, LaneKey, Road, TownConfig

STOP_ZONE_LENGTH = 5.0  # [m] of lane before a stop line labelled as that light's stop zone
RASTER_RESOLUTION = 0.25  # [m/px] of the semantic map of the town
TEXTURE_RESOLUTION = 0.15  # [m/px] of the rendered ground texture

# Raster classes of the town map (ground only; actors are added by the labeller).
GROUND_NONE = 0
GROUND_ROAD = 1
GROUND_SIDEWALK = 2


@dataclass(frozen=True)
class GroundRaster:
    """The town's ground classes on a regular plan grid.

    ``classes[i, j]`` is the class of the pixel centred at
    ``(x0 + (j + 0.5) res, y0 + (i + 0.5) res)``: rows run along +y, columns along +x.

    Attributes:
        origin: ``(x0, y0)`` of the grid's corner [m].
        resolution: pixel size [m].
        classes: ``(rows, cols)`` uint8 ground classes (``GROUND_*``).
        stop_zone: ``(rows, cols)`` int16, ``approach_id + 1`` inside a stop zone, else 0.
    """

    origin: np.ndarray
    resolution: float
    classes: np.ndarray
    stop_zone: np.ndarray

    def pixel(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Row and column of plan positions ``(..., 2)`` [m], and whether they are inside."""
        col = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        rows, cols = self.classes.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        return np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1), inside

    def ground_at(self, xy: np.ndarray) -> np.ndarray:
        """Ground class at plan positions ``(..., 2)`` [m]; outside the map is ``GROUND_NONE``."""
        row, col, inside = self.pixel(xy)
        return np.where(inside, self.classes[row, col], GROUND_NONE)

    def stop_zone_at(self, xy: np.ndarray) -> np.ndarray:
        """``approach_id + 1`` of the stop zone at plan positions ``(..., 2)`` [m], else 0."""
        row, col, inside = self.pixel(xy)
        return np.where(inside, self.stop_zone[row, col], 0)


@dataclass(frozen=True)
class RoadLayout:
    """What the ground is drawn from: junctions, roads, their lanes and connectors.

    Attributes:
        config: the town's options.
        junctions: junction name → plan position [m].
        roads: the roads.
        network: every lane (roads and junction connectors).
        successors: lane → the lanes it leads into.
    """

    config: TownConfig
    junctions: dict[str, np.ndarray]
    roads: list[Road]
    network: RoadNetwork
    successors: dict[LaneKey, list[LaneKey]]


def to_px(xy: np.ndarray, origin: np.ndarray, res: float) -> np.ndarray:
    """Plan positions [m] to cv2 fixed-point pixel coordinates (shift = 2)."""
    return np.round((xy - origin) / res * 4).astype(np.int32)


def _junction_polygon(
    jn: str, nodes: dict[str, np.ndarray], roads: list[Road], half: float
) -> np.ndarray:
    """Convex hull of the ends of the roads meeting at ``jn``, widened to ``half`` [m]."""
    corners = []
    for r in roads:
        for end, jj in ((0, r.junctions[0]), (-1, r.junctions[1])):
            if jj != jn:
                continue
            c = r.centreline
            p = c[end]
            d = c[1] - c[0] if end == 0 else c[-1] - c[-2]
            d = d / np.linalg.norm(d)
            n = np.array([-d[1], d[0]])
            corners += [p + half * n, p - half * n]
    corners.append(nodes[jn])
    return cv2.convexHull(np.array(corners, dtype=np.float32))[:, 0, :].astype(np.float64)


def rasterize(
    layout: RoadLayout, approaches: list[Approach], bounds: tuple[float, float, float, float]
) -> GroundRaster:
    """Draw the ground classes and stop zones of the town at ``RASTER_RESOLUTION``."""
    res = RASTER_RESOLUTION
    origin = np.array(bounds[:2])
    cols = int(np.ceil((bounds[2] - bounds[0]) / res))
    rows = int(np.ceil((bounds[3] - bounds[1]) / res))
    classes = np.zeros((rows, cols), np.uint8)
    draw_ground(classes, origin, res, layout)
    stop = np.zeros((rows, cols), np.int16)
    for ap in approaches:
        for k in ap.lane_keys:
            lane = layout.network.get_lane(k)
            s0 = max(0.0, lane.length - STOP_ZONE_LENGTH)
            seg = lane.points[lane.s >= s0]
            poly = np.concatenate(
                [offset_polyline(seg, LANE_WIDTH / 2), offset_polyline(seg, -LANE_WIDTH / 2)[::-1]]
            )
            cv2.fillPoly(stop, [to_px(poly, origin, res)], ap.approach_id + 1, shift=2)
    return GroundRaster(origin, res, classes, stop)


def draw_ground(
    image: np.ndarray,
    origin: np.ndarray,
    res: float,
    layout: RoadLayout,
    palette: dict[str, tuple[int, int, int]] | None = None,
) -> None:
    """Paint sidewalks, roads and junctions into ``image`` (class ids, or colours with a palette).

    ``origin`` is the world plan position [m] of the image's pixel (0, 0) corner and ``res`` its
    pixel size [m]. With ``palette`` the image is an RGB texture and lane markings are drawn too.
    """
    config, nodes, roads = layout.config, layout.junctions, layout.roads
    network, successors = layout.network, layout.successors
    half = config.road_half_width
    side = half + SIDEWALK_WIDTH

    def colour(name: str, cls: int):
        return palette[name] if palette else cls

    def fill(poly: np.ndarray, c) -> None:
        cv2.fillPoly(image, [to_px(poly, origin, res)], c, shift=2)

    def strip(line: np.ndarray, a: float, b: float) -> np.ndarray:
        return np.concatenate([offset_polyline(line, a), offset_polyline(line, b)[::-1]])

    for r in roads:
        fill(strip(r.centreline, side, -side), colour("sidewalk", GROUND_SIDEWALK))
    for jn in nodes:
        fill(_junction_polygon(jn, nodes, roads, side), colour("sidewalk", GROUND_SIDEWALK))
    for r in roads:
        fill(strip(r.centreline, half, -half), colour("road", GROUND_ROAD))
    for jn in nodes:
        fill(_junction_polygon(jn, nodes, roads, half), colour("road", GROUND_ROAD))
    edge_keys = {k for r in roads for k in (*r.forward, *r.backward)}
    for key, nxt in successors.items():
        if len(nxt) == 1 and key not in edge_keys:
            lane = network.get_lane(key)
            fill(
                strip(lane.points, LANE_WIDTH / 2 + 0.3, -LANE_WIDTH / 2 - 0.3),
                colour("road", GROUND_ROAD),
            )
    if palette is not None:
        _draw_markings(image, origin, res, layout, palette)


def _draw_markings(
    image: np.ndarray,
    origin: np.ndarray,
    res: float,
    layout: RoadLayout,
    palette: dict[str, tuple[int, int, int]],
) -> None:
    """Centre, kerb, lane and stop lines of every road, in ``palette``'s colours."""
    config, roads = layout.config, layout.roads
    half = config.road_half_width
    px_w = max(1, round(0.15 / res))
    for r in roads:
        for off in (-0.12, 0.12):  # double yellow centre line
            line = to_px(offset_polyline(r.centreline, off), origin, res)
            cv2.polylines(image, [line], False, palette["yellow"], px_w, shift=2)
        for off in (half - 0.25, -(half - 0.25)):  # solid kerb lines
            line = to_px(offset_polyline(r.centreline, off), origin, res)
            cv2.polylines(image, [line], False, palette["white"], px_w, shift=2)
        for k in range(1, config.lanes_per_direction):  # dashed lane separators
            for off in (k * LANE_WIDTH, -k * LANE_WIDTH):
                pts = offset_polyline(r.centreline, off)
                for i in range(0, len(pts) - 3, 9):
                    dash = to_px(pts[i : i + 4], origin, res)
                    cv2.polylines(image, [dash], False, palette["white"], px_w, shift=2)
    for r in roads:  # stop lines at both ends
        for line in (r.centreline, r.centreline[::-1]):
            p, d = line[-1], line[-1] - line[-2]
            d = d / np.linalg.norm(d)
            right = np.array([d[1], -d[0]])
            a, b = p - d * 0.3, p - d * 0.3 + right * half
            cv2.line(
                image,
                tuple(to_px(a, origin, res)),
                tuple(to_px(b, origin, res)),
                palette["white"],
                max(1, round(0.5 / res)),
                shift=2,
            )
