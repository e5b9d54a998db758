"""A town's road network: the junction graph, its roads and lanes, connectors and approaches.

Junction nodes on a jittered grid, joined by two-way roads that bow or snake between them; a
few grid edges are dropped so the town has both 3-way and 4-way junctions. Each road carries
``lanes_per_direction`` lanes each way; junctions are crossed on cubic Hermite connector lanes;
at junctions of degree >= 3 each approach gets a traffic light. All lane geometry lives in a
highway-env :class:`~highway_env.road.road.RoadNetwork` keyed by lane indices
``(from_node, to_node, k)``, with ``k = 0`` the rightmost lane of a road direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from highway_env.road.road import RoadNetwork

from nmr_env.lanes import SampledLane, offset_polyline, resample_polyline
from nmr_env.suites import GRADED_MAX_GRADE, check_hills_grade
from nmr_env.terrain import STREET_RELIEFS, check_relief

LaneKey = tuple[str, str, int]

LANE_WIDTH = 3.5  # [m]
#: A street relief's roads bow this share of ``max_bow`` and never snake: steep grids run
#: straight, and a lane on the inside of a bend is steeper than its road's centreline.
STREET_BOW_SHARE = 0.4
SIDEWALK_WIDTH = 3.0  # [m]


@dataclass(frozen=True)
class TownConfig:
    """Parameters of the town generator.

    Attributes:
        grid: junctions per side ``(nx, ny)``.
        spacing: mean distance between neighbouring junctions [m].
        jitter: uniform jitter of junction positions [m].
        lanes_per_direction: lanes in each direction of every road.
        max_bow: largest lateral deviation of a road from the chord between its junctions [m]
            (a street relief's roads bow :data:`STREET_BOW_SHARE` of it and do not snake).
        drop_edges: number of grid edges removed (keeps connectivity, no dead ends).
        max_grade: bound of the terrain gradient, hence of every lane's grade [m/m].
        flat: use ``h ≡ 0`` regardless of ``max_grade``.
        relief: the terrain's shape, one of :data:`nmr_env.terrain.RELIEF_NAMES`.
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
        check_relief(self.relief)
        check_hills_grade(self.max_grade, self.relief)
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


def junction_graph(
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


def lay_roads(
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
        straight = config.relief in STREET_RELIEFS
        bow = rng.uniform(-config.max_bow, config.max_bow)
        bow *= STREET_BOW_SHARE if straight else 1.0
        # sin^2 bows to one side, sin·sin^2 snakes; both leave the ends straight.
        shape = np.sin(np.pi * s / length) ** 2
        if rng.random() < 0.5 and not straight:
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


def connect_junctions(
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
