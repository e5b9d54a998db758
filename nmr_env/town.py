"""Town generation: ``seed -> Town``, a road network laid over a graded heightfield.

Layout: junction nodes on a jittered grid, joined by two-way roads that bow or snake between
them; a few grid edges are dropped so the town has both 3-way and 4-way junctions (and 2-way
bends at the corners). Each road carries ``lanes_per_direction`` lanes each way, sidewalks on
both sides and, at junctions of degree >= 3, a traffic light per approach. Junctions are crossed
on cubic Hermite connector lanes. All lane geometry lives in a highway-env
:class:`~highway_env.road.road.RoadNetwork` keyed by highway-env lane indices
``(from_node, to_node, k)``, with ``k = 0`` the rightmost lane of a road direction.

The road network is :mod:`nmr_env.road_network`'s, the ground raster and texture
:mod:`nmr_env.ground`'s. The layout is a function of the seed only; the terrain (graded or
flat) is drawn from a separate stream of the same seed, so a graded and a flat town with one
seed share their layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np
from highway_env.road.road import RoadNetwork

from nmr_env.ground import (
    GROUND_NONE,
    GROUND_ROAD,
    GROUND_SIDEWALK,
    RASTER_RESOLUTION,
    STOP_ZONE_LENGTH,
    TEXTURE_RESOLUTION,
    GroundRaster,
    RoadLayout,
    draw_ground,
    rasterize,
    to_px,
)
from nmr_env.lanes import SampledLane, offset_polyline
from nmr_env.road_network import (
    LANE_WIDTH,
    SIDEWALK_WIDTH,
    Approach,
    LaneKey,
    Road,
    TownConfig,
    connect_junctions,
    junction_graph,
    lay_roads,
)
from nmr_env.streets import TABLE_MARGIN, StreetTerrain, road_axis
from nmr_env.suites import grade_bound
from nmr_env.terrain import STREET_RELIEFS, Heightfield, Terrain

MARGIN = 45.0  # [m] of countryside around the outermost junctions
SPEED_LIMIT = 13.9  # [m/s], 50 km/h, urban
#: [m/s] the speed the towns' drivers keep on a free, straight road, under :data:`SPEED_LIMIT`
#: (the expert's cruise speed and the learned agents' cap).
CRUISE_SPEED = 9.0
LIGHT_POLE_SIZE = (0.24, 0.24, 4.2)  # (length, width, height) of a traffic-light pole [m]


@dataclass(frozen=True)
class Building:
    """A box-shaped building (static obstacle): plan centre [m], size ``(L, W, H)`` [m], yaw."""

    centre: np.ndarray
    size: np.ndarray
    yaw: float


@dataclass
class Town:
    """A generated town. Treat as read-only once built (the env shares it between episodes).

    Attributes:
        seed: the seed it was generated from.
        config: the generator's parameters.
        terrain: the heightfield.
        junctions: junction id -> plan position ``(2,)`` [m].
        degree: junction id -> number of roads meeting there.
        roads: the two-way roads.
        network: highway-env road network holding every lane.
        successors: lane key -> lane keys that continue it.
        turns: connector lane key -> ``"straight" | "left" | "right"``.
        approaches: signalised junction entries.
        approach_of_lane: incoming lane key -> approach id.
        sidewalks: plan polylines ``(M, 2)`` [m] along the middle of each sidewalk.
        buildings: static box obstacles beside the roads.
        raster: ground classes and stop zones.
        bounds: ``(x_min, y_min, x_max, y_max)`` of the mapped area [m].
    """

    seed: int
    config: TownConfig
    terrain: Heightfield
    junctions: dict[str, np.ndarray]
    degree: dict[str, int]
    roads: list[Road]
    network: RoadNetwork
    successors: dict[LaneKey, list[LaneKey]]
    turns: dict[LaneKey, str]
    approaches: list[Approach]
    approach_of_lane: dict[LaneKey, int]
    sidewalks: list[np.ndarray]
    buildings: list[Building]
    raster: GroundRaster
    bounds: tuple[float, float, float, float]
    road_of_lane: dict[LaneKey, int] = field(default_factory=dict)

    @property
    def layout(self) -> RoadLayout:
        """The junctions, roads and lanes the ground is drawn from."""
        return RoadLayout(self.config, self.junctions, self.roads, self.network, self.successors)

    def lane(self, key: LaneKey) -> SampledLane:
        """The lane with highway-env index ``key``."""
        return self.network.get_lane(key)

    @cached_property
    def lane_boxes(self) -> tuple[list[LaneKey], np.ndarray]:
        """Every lane key and its plan bounding box ``(n, 4)`` widened by a lane width [m]."""
        keys = list(self.successors)
        boxes = np.array(
            [
                [
                    *(self.lane(k).points.min(0) - LANE_WIDTH),
                    *(self.lane(k).points.max(0) + LANE_WIDTH),
                ]
                for k in keys
            ]
        )
        return keys, boxes

    @property
    def edge_lanes(self) -> list[LaneKey]:
        """Lanes along roads (not junction connectors), in a stable order."""
        return [k for r in self.roads for k in (*r.forward, *r.backward)]


def generate_town(seed: int, config: TownConfig | None = None) -> Town:
    """Generate the town of ``seed`` (deterministic).

    Two random streams: the layout (``[seed, 0]``: junction jitter, dropped edges, road bows,
    buildings, drawn in that order) and the terrain (``[seed, 1]``), so a flat and a graded
    town of one seed share their layout, whatever their relief. A street relief (``hills``)
    is drawn over the laid roads; a wave relief over the town's bounds.
    """
    config = config or TownConfig()
    rng = np.random.default_rng([seed, 0])  # layout stream
    nodes, edges = junction_graph(rng, config)
    pts = np.stack(list(nodes.values()))
    bounds = (
        float(pts[:, 0].min() - MARGIN),
        float(pts[:, 1].min() - MARGIN),
        float(pts[:, 0].max() + MARGIN),
        float(pts[:, 1].max() + MARGIN),
    )
    terrain_rng = np.random.default_rng([seed, 1])  # terrain stream, independent of the layout
    grade = grade_bound(config.max_grade, config.flat)
    network = RoadNetwork()
    roads, road_of_lane = lay_roads(rng, config, nodes, edges, network)
    terrain = _terrain(terrain_rng, config, nodes, roads, bounds, grade)
    links = connect_junctions(
        network, nodes, roads, config.lanes_per_direction, config.junction_radius
    )
    half_w = config.road_half_width
    sidewalks = [
        offset_polyline(r.centreline, side * (half_w + SIDEWALK_WIDTH / 2))
        for r in roads
        for side in (-1.0, 1.0)
    ]
    layout = RoadLayout(config, nodes, roads, network, links.successors)
    raster = rasterize(layout, links.approaches, bounds)
    buildings = _place_buildings(rng, raster, bounds)
    return Town(
        seed=seed,
        config=config,
        terrain=terrain,
        junctions=nodes,
        degree=links.degree,
        roads=roads,
        network=network,
        successors=links.successors,
        turns=links.turns,
        approaches=links.approaches,
        approach_of_lane=links.approach_of_lane,
        sidewalks=sidewalks,
        buildings=buildings,
        raster=raster,
        bounds=bounds,
        road_of_lane=road_of_lane,
    )


def _terrain(
    rng: np.random.Generator,
    config: TownConfig,
    nodes: dict[str, np.ndarray],
    roads: list[Road],
    bounds: tuple[float, float, float, float],
    grade: float,
) -> Heightfield:
    """The town's heightfield: waves over ``bounds``, or streets over ``roads`` (``hills``)."""
    if grade == 0:
        return Terrain.flat()
    if config.relief not in STREET_RELIEFS:
        return Terrain.generate(rng, bounds, grade, config.relief)
    axes = [
        road_axis(r.junctions, (nodes[r.junctions[0]], nodes[r.junctions[1]]), r.centreline)
        for r in roads
    ]
    corridor = config.road_half_width + SIDEWALK_WIDTH
    table = config.junction_radius + TABLE_MARGIN
    return StreetTerrain.generate(rng, nodes, axes, corridor, table, bounds, grade)


def _place_buildings(
    rng: np.random.Generator, raster: GroundRaster, bounds: tuple[float, float, float, float]
) -> list[Building]:
    """Scatter box buildings on free ground, at least 4 m from any sidewalk or road."""
    free = (raster.classes == GROUND_NONE).astype(np.uint8)
    clearance = int(4.0 / raster.resolution)
    free = cv2.erode(free, np.ones((2 * clearance + 1, 2 * clearance + 1), np.uint8))
    buildings: list[Building] = []
    for _ in range(120):
        centre = rng.uniform(bounds[:2], bounds[2:])
        size = np.array([rng.uniform(8, 20), rng.uniform(8, 16), rng.uniform(5, 16)])
        yaw = float(rng.uniform(0, np.pi))
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s], [s, c]])
        corners = (rot @ (np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * size[:2] / 2).T).T
        probe = np.concatenate([corners + centre, [centre]])
        row, col, inside = raster.pixel(probe)
        if not inside.all() or not free[row, col].all():
            continue
        if any(
            np.linalg.norm(b.centre - centre) < (b.size[:2].max() + size[:2].max()) / 2 + 2
            for b in buildings
        ):
            continue
        mask = np.zeros_like(free)
        cv2.fillPoly(mask, [to_px(corners + centre, raster.origin, raster.resolution)], 1, shift=2)
        if (mask & (1 - free)).any():
            continue
        buildings.append(Building(centre, size, yaw))
    return buildings


def locate_lane(
    town: Town, xy: np.ndarray, yaw: float, hint: LaneKey | None = None
) -> tuple[LaneKey, float, float] | None:
    """The lane under plan position ``xy`` [m] heading ``yaw`` [rad]: ``(key, s, r)`` or None.

    A lane qualifies when the point lies within it (``0 <= s <= length``, ``|r| <= width / 2``)
    and the heading is within 60° of the lane's; the ``hint`` wins ties (lane continuity).
    """
    keys, boxes = town.lane_boxes
    inside = np.all((boxes[:, :2] <= xy) & (xy <= boxes[:, 2:]), axis=1)
    best: tuple[float, tuple[LaneKey, float, float]] | None = None
    for i in np.nonzero(inside)[0]:
        key = keys[i]
        lane = town.lane(key)
        s, r = lane.local_coordinates(xy)
        if not (0.0 <= s <= lane.length and abs(r) <= lane.width / 2):
            continue
        if np.cos(yaw - lane.heading_at(s)) < 0.5:
            continue
        rank = abs(r) - (1.0 if key == hint else 0.0)
        if best is None or rank < best[0]:
            best = (rank, (key, s, r))
    return None if best is None else best[1]


__all__ = [
    "CRUISE_SPEED", "GROUND_NONE", "GROUND_ROAD", "GROUND_SIDEWALK", "LANE_WIDTH",
    "LIGHT_POLE_SIZE", "MARGIN", "RASTER_RESOLUTION", "SIDEWALK_WIDTH", "SPEED_LIMIT",
    "STOP_ZONE_LENGTH", "TEXTURE_RESOLUTION", "Approach", "Building", "GroundRaster", "LaneKey",
    "Road", "RoadLayout", "Town", "TownConfig", "draw_ground", "generate_town", "locate_lane",
]  # fmt: skip
