"""Routes: a lane sequence through the town, its dense polyline and sparse target points.

A route is planned as a random walk over the lane graph from a random road lane, turning at
junctions, until it reaches the requested length. The agent sees only the sparse targets, one
at a time (CARLA's global plan, down-sampled); progress is measured by projecting the ego on the
dense polyline within a window around the last progress, so loops and crossings of the route
cannot make progress jump.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmr_env.town import LaneKey, Town

START_OFFSET = 8.0  # the route starts this far into its first lane [m]
SEARCH_BACK = 10.0  # progress search window behind the last progress [m]
SEARCH_AHEAD = 40.0  # and ahead of it [m]


#: [m] a route target is dropped (the next one shown) this far before the progress reaches it.
TARGET_DROP = 2.0


@dataclass(frozen=True)
class Route:
    """A planned route.

    Attributes:
        lanes: lane keys in driving order (roads and junction connectors).
        points: ``(M, 2)`` dense plan polyline [m], 1 m apart.
        s: ``(M,)`` arc length of each point [m].
        targets: ``(K, 2)`` sparse target points [m]; the last is the route's end.
        target_s: ``(K,)`` arc length of each target [m].
    """

    lanes: tuple[LaneKey, ...]
    points: np.ndarray
    s: np.ndarray
    targets: np.ndarray
    target_s: np.ndarray

    @property
    def length(self) -> float:
        """Route length [m]."""
        return float(self.s[-1])

    def heading_at(self, i: int) -> float:
        """Heading [rad] of the polyline at point index ``i``."""
        j = min(max(i, 0), len(self.points) - 2)
        d = self.points[j + 1] - self.points[j]
        return float(np.arctan2(d[1], d[0]))


def plan_route(town: Town, rng: np.random.Generator, length: float, target_spacing: float) -> Route:
    """A random route of ``length`` [m] with targets every ``target_spacing`` [m]."""
    lanes_all = [k for k in town.edge_lanes if town.lane(k).length > 2 * START_OFFSET]
    key = lanes_all[rng.integers(len(lanes_all))]
    lanes = [key]
    total = town.lane(key).length - START_OFFSET
    while total < length:
        options = town.successors[lanes[-1]]
        # Prefer not to revisit a road already on the route (keeps routes from looping).
        fresh = [
            o
            for o in options
            if town.successors[o][0] not in lanes
            and town.road_of_lane.get(town.successors[o][0])
            not in {town.road_of_lane.get(k) for k in lanes}
        ]
        nxt = (fresh or options)[rng.integers(len(fresh or options))]
        lanes.append(nxt)
        total += town.lane(nxt).length
    pieces = []
    for i, k in enumerate(lanes):
        lane = town.lane(k)
        start = START_OFFSET if i == 0 else 0.0
        pts = lane.points[lane.s >= start]
        pieces.append(pts if i == 0 else pts[1:])
    pts = np.concatenate(pieces)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    keep = s <= length
    pts, s = pts[keep], s[keep]
    n_t = max(1, int(np.ceil(s[-1] / target_spacing)))
    target_s = np.minimum(np.arange(1, n_t + 1) * target_spacing, s[-1])
    targets = np.stack([np.interp(target_s, s, pts[:, 0]), np.interp(target_s, s, pts[:, 1])], 1)
    return Route(tuple(lanes), pts, s, targets, target_s)


class RouteTracker:
    """Progress of the ego along a route, and its distance from it."""

    def __init__(self, route: Route) -> None:
        self.route = route
        self.index = 0  # dense point index of the current progress
        self.progress = 0.0  # [m], never decreases
        self.distance = 0.0  # [m] from the ego to the route

    def update(self, xy: np.ndarray) -> float:
        """Project ``xy`` [m] on the route; returns the progress gained this call [m]."""
        r = self.route
        lo = int(np.searchsorted(r.s, r.s[self.index] - SEARCH_BACK))
        hi = int(np.searchsorted(r.s, r.s[self.index] + SEARCH_AHEAD)) + 1
        d = np.linalg.norm(r.points[lo:hi] - xy, axis=1)
        i = lo + int(np.argmin(d))
        self.distance = float(d[i - lo])
        # Refine on the neighbouring segment.
        s_here = r.s[i]
        j = min(i, len(r.points) - 2)
        seg = r.points[j + 1] - r.points[j]
        t = float(np.clip(np.dot(xy - r.points[j], seg) / max(np.dot(seg, seg), 1e-9), 0, 1))
        s_here = r.s[j] + t * (r.s[j + 1] - r.s[j])
        gain = max(0.0, s_here - self.progress)
        if gain > 0:
            self.progress = s_here
            self.index = i
        return gain

    def next_target(self, min_ahead: float = TARGET_DROP) -> int:
        """Index of the first target more than ``min_ahead`` [m] ahead of the progress."""
        ahead = np.nonzero(self.route.target_s > self.progress + min_ahead)[0]
        return int(ahead[0]) if len(ahead) else len(self.route.target_s) - 1
