"""Town generation: ``seed -> Town``, a road network laid over a graded heightfield.

Layout: junction nodes on a jittered grid, joined by two-way roads that bow or snake between
them; a few grid edges are dropped so the town has both 3-way and 4-way junctions (and 2-way
bends at the corners). Each road carries ``lanes_per_direction`` lanes each way, sidewalks on
both sides and, at junctions of degree >= 3, a traffic light per approach. Junctions are crossed
on cubic Hermite connector lanes. All lane geometry lives in a highway-env
:class:`~highway_env.road.road.RoadNetwork` keyed by highway-env lane indices
``(from_node, to_node, k)``, with ``k = 0`` the rightmost lane of a road direction.

The layout is a function of the seed only; the terrain (graded or flat) is drawn from a separate
stream of the same seed, so a graded and a flat town with one seed share their layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np
from highway_env.road.road import RoadNetwork

from nmr_env.lanes import SampledLane, offset_polyline, resample_polyline
from nmr_env.suites import GRADED_MAX_GRADE, grade_bound
from nmr_env.terrain import Terrain, relief_shape

LaneKey = tuple[str, str, int]

LANE_WIDTH = 3.5  # [m]
SIDEWALK_WIDTH = 3.0  # [m]
STOP_ZONE_LENGTH = 5.0  # [m] of lane before a stop line labelled as that light's stop zone
RASTER_RESOLUTION = 0.25  # [m/px] of the semantic map of the town
TEXTURE_RESOLUTION = 0.15  # [m/px] of the rendered ground texture
MARGIN = 45.0  # [m] of countryside around the outermost junctions
SPEED_LIMIT = 13.9  # [m/s], 50 km/h, urban
#: [m/s] the speed the towns' drivers keep on a free, straight road, under :data:`SPEED_LIMIT`
#: (the expert's cruise speed and the learned agents' cap).
CRUISE_SPEED = 9.0
LIGHT_POLE_SIZE = (0.24, 0.24, 4.2)  # (length, width, height) of a traffic-light pole [m]

# Raster classes of the town map (ground only; actors are added by the labeller).
GROUND_NONE = 0
GROUND_ROAD = 1
GROUND_SIDEWALK = 2


@dataclass(frozen=True)
class TownConfig:
    """Parameters of the town generator.

    Attributes:
        grid: junctions per side ``(nx, ny)``.
        spacing: mean distance between neighbouring junctions [m].
        jitter: uniform jitter of junction positions [m].
        lanes_per_direction: lanes in each direction of every road.
        max_bow: largest lateral deviation of a road from the chord between its junctions [m].
        drop_edges: number of grid edges removed (keeps connectivity, no dead ends).
        max_grade: bound of the terrain gradient, hence of every lane's grade [m/m].
        flat: use ``h ≡ 0`` regardless of ``max_grade``.
        relief: the terrain's wave shape, a key of :data:`nmr_env.terrain.RELIEFS`.
    """

    grid: tuple[int, int] = (3, 3)
    spacing: float = 100.0
    jitter: float = 10.0
    lanes_per_direction: int = 2
    max_bow: float = 7.0
    drop_edges: int = 1
    max_grade: float = GRADED_MAX_GRADE
    flat: bool = False
    relief: str = "rolling"

    def __post_init__(self) -> None:
        if min(self.grid) < 2:
            raise ValueError(f"grid must be at least (2, 2), got {self.grid}")
        if self.lanes_per_direction < 1:
            raise ValueError(f"lanes_per_direction must be >= 1, got {self.lanes_per_direction}")
        if self.max_grade < 0:
            raise ValueError(f"max_grade must be >= 0, got {self.max_grade}")
        relief_shape(self.relief)  # validates
        if self.spacing < 60:
            raise ValueError(f"spacing must be >= 60 m, got {self.spacing}")

    @property
    def road_half_width(self) -> float:
        """Distance from a road's centreline to its kerb [m]."""
        return self.lanes_per_direction * LANE_WIDTH

    @property
    def junction_radius(self) -> float:
        """Distance from a junction's centre to where its roads begin [m]."""
        return self.road_half_width + SIDEWALK_WIDTH + 2.0


@dataclass(frozen=True)
class Approach:
    """One signalised entry into a junction: the stop line at the end of an incoming road.

    Attributes:
        approach_id: index into :attr:`Town.approaches`.
        junction: id of the junction.
        slot: position of this approach in the junction's signal cycle.
        lane_keys: incoming lanes that stop at this line.
        stop_line: ``(2, 2)`` end points of the stop line in the plan [m].
        heading: direction of travel across the stop line [rad].
        light_position: ``(2,)`` plan position of the near-side signal pole, beside the stop
            line on the kerb side [m].
        far_light_position: ``(2,)`` plan position of the far-side signal pole, across the
            junction on the far kerb side, where a car standing at the line sees it ahead [m].
    """

    approach_id: int
    junction: str
    slot: int
    lane_keys: tuple[LaneKey, ...]
    stop_line: np.ndarray
    heading: float
    light_position: np.ndarray
    far_light_position: np.ndarray

    @property
    def signal_poles(self) -> tuple[np.ndarray, np.ndarray]:
        """Plan positions [m] of the approach's two signal heads' poles (near side, far side)."""
        return self.light_position, self.far_light_position


@dataclass(frozen=True)
class Road:
    """A two-way road between two junctions.

    Attributes:
        road_id: index into :attr:`Town.roads`.
        junctions: ``(a, b)`` junction ids; the centreline runs from ``a`` to ``b``.
        centreline: ``(M, 2)`` plan polyline [m] between the junction boundaries.
        forward: lane keys from ``a`` to ``b``, rightmost first.
        backward: lane keys from ``b`` to ``a``, rightmost first.
    """

    road_id: int
    junctions: tuple[str, str]
    centreline: np.ndarray
    forward: tuple[LaneKey, ...]
    backward: tuple[LaneKey, ...]


@dataclass(frozen=True)
class Building:
    """A box-shaped building (static obstacle): plan centre [m], size ``(L, W, H)`` [m], yaw."""

    centre: np.ndarray
    size: np.ndarray
    yaw: float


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
    terrain: Terrain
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


def _drop_edges(
    rng: np.random.Generator, nodes: list[str], edges: list[tuple[str, str]], n_drop: int
) -> list[tuple[str, str]]:
    """Remove up to ``n_drop`` grid edges.

    The graph stays connected and free of dead ends, with at least one 4-way and one 3-way
    junction.
    """
    edges = list(edges)
    for _ in range(n_drop):
        order = rng.permutation(len(edges))
        for i in order:
            trial = edges[:i] + edges[i + 1 :]
            deg = {n: 0 for n in nodes}
            for a, b in trial:
                deg[a] += 1
                deg[b] += 1
            degrees = list(deg.values())
            if min(degrees) < 2 or 4 not in degrees or 3 not in degrees:
                continue
            if _connected(nodes, trial):
                edges = trial
                break
    return edges


def _connected(nodes: list[str], edges: list[tuple[str, str]]) -> bool:
    adj: dict[str, set[str]] = {n: set() for n in nodes}
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    seen, stack = {nodes[0]}, [nodes[0]]
    while stack:
        for m in adj[stack.pop()] - seen:
            seen.add(m)
            stack.append(m)
    return len(seen) == len(nodes)


def _hermite(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, n: int = 24) -> np.ndarray:
    """Cubic Hermite curve from ``p0`` heading ``h0`` to ``p1`` heading ``h1`` [m, rad]."""
    chord = float(np.linalg.norm(p1 - p0))
    # Tangent length ~ 1.2 chord makes a 90° turn close to a circular arc.
    m0 = 1.2 * chord * np.array([np.cos(h0), np.sin(h0)])
    m1 = 1.2 * chord * np.array([np.cos(h1), np.sin(h1)])
    t = np.linspace(0.0, 1.0, n)[:, None]
    h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
    h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
    return h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def generate_town(seed: int, config: TownConfig | None = None) -> Town:
    """Generate the town of ``seed`` (deterministic).

    Two random streams: the layout (``[seed, 0]``: junction jitter, dropped edges, road bows,
    buildings, drawn in that order) and the terrain (``[seed, 1]``), so a flat and a graded
    town of one seed share their layout.
    """
    config = config or TownConfig()
    rng = np.random.default_rng([seed, 0])  # layout stream
    nodes, edges = _junction_graph(rng, config)
    pts = np.stack(list(nodes.values()))
    bounds = (
        float(pts[:, 0].min() - MARGIN),
        float(pts[:, 1].min() - MARGIN),
        float(pts[:, 0].max() + MARGIN),
        float(pts[:, 1].max() + MARGIN),
    )
    terrain_rng = np.random.default_rng([seed, 1])  # terrain stream, independent of the layout
    grade = grade_bound(config.max_grade, config.flat)
    terrain = Terrain.generate(terrain_rng, bounds, grade, config.relief)
    network = RoadNetwork()
    roads, road_of_lane = _lay_roads(rng, config, nodes, edges, network)
    links = _connect_junctions(
        network, nodes, roads, config.lanes_per_direction, config.junction_radius
    )
    half_w = config.road_half_width
    sidewalks = [
        offset_polyline(r.centreline, side * (half_w + SIDEWALK_WIDTH / 2))
        for r in roads
        for side in (-1.0, 1.0)
    ]
    layout = RoadLayout(config, nodes, roads, network, links.successors)
    raster = _rasterize(layout, links.approaches, bounds)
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


def _junction_graph(
    rng: np.random.Generator, config: TownConfig
) -> tuple[dict[str, np.ndarray], list[tuple[str, str]]]:
    """Jittered junction positions [m] on the grid, and the road edges between them."""
    nx, ny = config.grid
    nodes: dict[str, np.ndarray] = {}
    for i in range(nx):
        for j in range(ny):
            jit = rng.uniform(-config.jitter, config.jitter, 2)
            nodes[f"J{i}{j}"] = np.array([i * config.spacing, j * config.spacing]) + jit
    grid_edges = [(f"J{i}{j}", f"J{i + 1}{j}") for i in range(nx - 1) for j in range(ny)]
    grid_edges += [(f"J{i}{j}", f"J{i}{j + 1}") for i in range(nx) for j in range(ny - 1)]
    return nodes, _drop_edges(rng, list(nodes), grid_edges, config.drop_edges)


def _lay_roads(
    rng: np.random.Generator,
    config: TownConfig,
    nodes: dict[str, np.ndarray],
    edges: list[tuple[str, str]],
    network: RoadNetwork,
) -> tuple[list[Road], dict[LaneKey, int]]:
    """One bowed or snaking road per edge, its lanes added to ``network``; lane → road index."""
    roads: list[Road] = []
    road_of_lane: dict[LaneKey, int] = {}
    r_j, n_l = config.junction_radius, config.lanes_per_direction
    for idx, (a, b) in enumerate(edges):
        pa, pb = nodes[a], nodes[b]
        d = (pb - pa) / np.linalg.norm(pb - pa)
        start, end = pa + r_j * d, pb - r_j * d
        length = float(np.linalg.norm(end - start))
        s = np.linspace(0.0, length, max(2, int(length) + 1))
        bow = rng.uniform(-config.max_bow, config.max_bow)
        # sin^2 bows to one side, sin·sin^2 snakes; both leave the ends straight.
        shape = np.sin(np.pi * s / length) ** 2
        if rng.random() < 0.5:
            shape = shape * np.sin(2 * np.pi * s / length) * 1.5
        left = np.array([-d[1], d[0]])
        centre = resample_polyline(start + s[:, None] * d + (bow * shape)[:, None] * left)
        fwd, bwd = [], []
        for k in range(n_l):
            off = (n_l - k - 0.5) * LANE_WIDTH  # lane k = 0 is the rightmost
            key_f = (f"{a}>{b}", f"{a}>{b}|", k)
            key_b = (f"{b}>{a}", f"{b}>{a}|", k)
            network.add_lane(
                key_f[0], key_f[1], SampledLane(offset_polyline(centre, -off), LANE_WIDTH)
            )
            network.add_lane(
                key_b[0], key_b[1], SampledLane(offset_polyline(centre[::-1], -off), LANE_WIDTH)
            )
            fwd.append(key_f)
            bwd.append(key_b)
            road_of_lane[key_f] = road_of_lane[key_b] = idx
        roads.append(Road(idx, (a, b), centre, tuple(fwd), tuple(bwd)))
    return roads, road_of_lane


@dataclass
class _Links:
    """How the junctions connect the roads' lanes (see :class:`Town`)."""

    degree: dict[str, int]
    successors: dict[LaneKey, list[LaneKey]] = field(default_factory=dict)
    turns: dict[LaneKey, str] = field(default_factory=dict)
    approaches: list[Approach] = field(default_factory=list)
    approach_of_lane: dict[LaneKey, int] = field(default_factory=dict)


def _connect_junctions(
    network: RoadNetwork,
    nodes: dict[str, np.ndarray],
    roads: list[Road],
    n_l: int,
    r_j: float,
) -> _Links:
    """Connector lanes through every junction (no U-turns) and the signalled approaches.

    ``r_j``: the junction radius [m] (:attr:`TownConfig.junction_radius`).
    """
    names = list(nodes)
    incoming: dict[str, list[tuple[tuple[LaneKey, ...], str]]] = {n: [] for n in names}
    outgoing: dict[str, list[tuple[tuple[LaneKey, ...], str]]] = {n: [] for n in names}
    for r in roads:
        a, b = r.junctions
        incoming[b].append((r.forward, a))
        outgoing[a].append((r.forward, b))
        incoming[a].append((r.backward, b))
        outgoing[b].append((r.backward, a))
    links = _Links(degree={n: len(incoming[n]) for n in names})
    for jn in names:
        centre_j = nodes[jn]
        ins = sorted(
            incoming[jn],
            key=lambda g: np.arctan2(*(network.get_lane(g[0][0]).points[-1] - centre_j)[::-1]),
        )
        for slot, (in_keys, src) in enumerate(ins):
            in_lanes = [network.get_lane(k) for k in in_keys]
            h_in = in_lanes[0].heading_at(in_lanes[0].length)
            straight = None
            for out_keys, dst in outgoing[jn]:
                if dst != src:  # no U-turns
                    if _add_connectors(network, links, jn, in_keys, h_in, out_keys, n_l):
                        straight = out_keys
            if links.degree[jn] >= 3:
                _add_approach(network, links, jn, slot, in_keys, h_in, centre_j, r_j, straight)
    return links


def _add_connectors(
    network: RoadNetwork,
    links: _Links,
    junction: str,
    in_keys: tuple[LaneKey, ...],
    h_in: float,
    out_keys: tuple[LaneKey, ...],
    n_l: int,
) -> bool:
    """Connector lanes from ``in_keys`` to ``out_keys``: every lane straight on, one for a turn.

    Returns whether ``out_keys`` is the straight-on exit.
    """
    in_lanes = [network.get_lane(k) for k in in_keys]
    out_lanes = [network.get_lane(k) for k in out_keys]
    h_out = out_lanes[0].heading_at(0.0)
    dh = _wrap(h_out - h_in)
    if links.degree[junction] <= 2 or abs(dh) < np.radians(35):
        turn, pairs = "straight", [(k, k) for k in range(n_l)]
    elif dh > 0:
        turn, pairs = "left", [(n_l - 1, n_l - 1)]
    else:
        turn, pairs = "right", [(0, 0)]
    for ki, ko in pairs:
        li, lo = in_lanes[ki], out_lanes[ko]
        pts_c = _hermite(li.points[-1], h_in, lo.points[0], h_out)
        key_c = (
            in_keys[ki][1],
            out_keys[ko][0],
            len(network.graph.get(in_keys[ki][1], {}).get(out_keys[ko][0], [])),
        )
        network.add_lane(key_c[0], key_c[1], SampledLane(pts_c, LANE_WIDTH))
        links.successors.setdefault(in_keys[ki], []).append(key_c)
        links.successors[key_c] = [out_keys[ko]]
        links.turns[key_c] = turn
    return turn == "straight"


def _add_approach(
    network: RoadNetwork,
    links: _Links,
    junction: str,
    slot: int,
    in_keys: tuple[LaneKey, ...],
    h_in: float,
    centre: np.ndarray,
    radius: float,
    straight: tuple[LaneKey, ...] | None,
) -> None:
    """The signalled approach of the lanes ``in_keys``: stop line kerb to kerb, signal poles.

    The near pole stands on the sidewalk beside the line's kerb end; the far pole on the kerb-side
    sidewalk where the ``straight`` exit's lanes begin, or, at an approach with no straight exit
    (a T junction's stem), straight ahead beyond the junction (``radius`` [m] from its
    ``centre``, plus half a sidewalk) at the near pole's offset to the right.
    """
    aid = len(links.approaches)
    ends = np.stack([network.get_lane(k).points[-1] for k in in_keys])
    right = np.array([np.sin(h_in), -np.cos(h_in)])
    kerb_right = ends[0] + right * LANE_WIDTH / 2
    kerb_left = ends[-1] - right * LANE_WIDTH / 2
    pole = ends[0] + right * (LANE_WIDTH / 2 + SIDEWALK_WIDTH / 2)
    if straight is not None:
        out = network.get_lane(straight[0])
        h_out = out.heading_at(0.0)
        right_out = np.array([np.sin(h_out), -np.cos(h_out)])
        far = out.points[0] + right_out * (LANE_WIDTH / 2 + SIDEWALK_WIDTH / 2)
    else:
        forward = np.array([np.cos(h_in), np.sin(h_in)])
        lateral = float((pole - centre) @ right)
        far = centre + forward * (radius + SIDEWALK_WIDTH / 2) + right * lateral
    stop_line = np.stack([kerb_right, kerb_left])
    links.approaches.append(
        Approach(aid, junction, slot, tuple(in_keys), stop_line, h_in, pole, far)
    )
    for k in in_keys:
        links.approach_of_lane[k] = aid


def _to_px(xy: np.ndarray, origin: np.ndarray, res: float) -> np.ndarray:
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


def _rasterize(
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
            cv2.fillPoly(stop, [_to_px(poly, origin, res)], ap.approach_id + 1, shift=2)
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
        cv2.fillPoly(image, [_to_px(poly, origin, res)], c, shift=2)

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
            line = _to_px(offset_polyline(r.centreline, off), origin, res)
            cv2.polylines(image, [line], False, palette["yellow"], px_w, shift=2)
        for off in (half - 0.25, -(half - 0.25)):  # solid kerb lines
            line = _to_px(offset_polyline(r.centreline, off), origin, res)
            cv2.polylines(image, [line], False, palette["white"], px_w, shift=2)
        for k in range(1, config.lanes_per_direction):  # dashed lane separators
            for off in (k * LANE_WIDTH, -k * LANE_WIDTH):
                pts = offset_polyline(r.centreline, off)
                for i in range(0, len(pts) - 3, 9):
                    dash = _to_px(pts[i : i + 4], origin, res)
                    cv2.polylines(image, [dash], False, palette["white"], px_w, shift=2)
    for r in roads:  # stop lines at both ends
        for line in (r.centreline, r.centreline[::-1]):
            p, d = line[-1], line[-1] - line[-2]
            d = d / np.linalg.norm(d)
            right = np.array([d[1], -d[0]])
            a, b = p - d * 0.3, p - d * 0.3 + right * half
            cv2.line(
                image,
                tuple(_to_px(a, origin, res)),
                tuple(_to_px(b, origin, res)),
                palette["white"],
                max(1, round(0.5 / res)),
                shift=2,
            )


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
        cv2.fillPoly(mask, [_to_px(corners + centre, raster.origin, raster.resolution)], 1, shift=2)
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
