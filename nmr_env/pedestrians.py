"""Pedestrians: walkers pacing the sidewalks and jaywalkers that cross mid-block.

A jaywalker waits on the sidewalk at a crossing point and steps onto the road when the ego comes
within its trigger distance (CARLA's "pedestrian crossing" scenario) or when its own timer runs
out and the ego is not within ``LOOK_DISTANCE`` (it looks before it steps out), walks straight
across at walking speed, and waits on the far side. A crossing walker never walks into the ego:
while the ego's body stands in its next :data:`YIELD_LOOKAHEAD` seconds of walking it waits, and
after :data:`YIELD_PATIENCE` seconds of waiting it turns back to the kerb it came from.
Crossing points are put on the ego's route just past crests where possible (see
:func:`crest_crossings`), where the cameras see the pedestrian late.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from nmr_env.polyline import interp_at, segment_index
from nmr_env.terrain import STREET_RELIEFS
from nmr_env.town import SIDEWALK_WIDTH, Town

PEDESTRIAN_SIZE = (0.5, 0.6, 1.75)  # (length, width, height) [m]
JAYWALK_COOLDOWN = (20.0, 50.0)  # range of waiting times between two crossings [s]
TRIGGER_DISTANCE = (22.0, 34.0)  # range of ego distances that start a crossing [m]
LOOK_DISTANCE = 18.0  # a timer-started crossing waits while the ego is closer than this [m]
YIELD_LOOKAHEAD = 0.8  # [s] of walking ahead that must be clear of the ego's body
YIELD_MARGIN = 0.3  # [m] kept between a walker and the ego's body
YIELD_PATIENCE = 6.0  # [s] a walker waits for the ego before it turns back


@dataclass
class Pedestrian:
    """One pedestrian moving along a polyline ``path`` ``(M, 2)`` [m].

    Walkers go back and forth along a sidewalk; jaywalkers' paths are the two-point crossing
    segment across a road.

    Attributes:
        actor_id: unique id among the episode's actors.
        jaywalker: whether it crosses roads (else it keeps to the sidewalk).
        path: ``(M, 2)`` plan polyline [m].
        s: arc length along ``path`` [m].
        direction: +1 or -1 along the path.
        walk_speed: walking speed [m/s].
        crossing: a jaywalker currently on the road.
        wait_until: a waiting jaywalker crosses by itself at this time [s].
        trigger_distance: a waiting jaywalker crosses when the ego is this close [m].
        armed: whether the ego's approach can still trigger a crossing.
        yielding: seconds a crossing walker has been waiting for the ego (0: walking) [s].
        repeat: a jaywalker crosses again after its cooldown (a scenario event's walker
            crosses once).
    """

    actor_id: int
    jaywalker: bool
    path: np.ndarray
    s: float
    direction: float
    walk_speed: float
    crossing: bool = False
    wait_until: float = np.inf
    trigger_distance: float = 0.0
    armed: bool = True
    yielding: float = 0.0
    repeat: bool = True

    def __post_init__(self) -> None:
        seg = np.linalg.norm(np.diff(self.path, axis=0), axis=1)
        # Arc lengths and path in Python floats for the scalar lookups (nmr_env.polyline): a
        # walker's pose is asked for one at a time, several times a step.
        self._s_list = np.concatenate([[0.0], np.cumsum(seg)]).tolist()
        self._x_list, self._y_list = self.path[:, 0].tolist(), self.path[:, 1].tolist()

    def __deepcopy__(self, memo: dict) -> Pedestrian:
        """A copy whose path geometry (never changed after construction) is shared."""
        out = copy.copy(self)
        memo[id(self)] = out
        return out

    @property
    def length(self) -> float:
        """Length of the path [m]."""
        return self._s_list[-1]

    def position(self) -> np.ndarray:
        """Plan position ``(2,)`` [m]."""
        return np.array(interp_at(float(self.s), self._s_list, self._x_list, self._y_list))

    def heading(self) -> float:
        """Walking direction [rad]."""
        i = segment_index(float(self.s), self._s_list)
        dx = (self._x_list[i + 1] - self._x_list[i]) * self.direction
        dy = (self._y_list[i + 1] - self._y_list[i]) * self.direction
        return float(np.arctan2(dy, dx))  # numpy's, not libm's: they differ in the last bit

    @property
    def speed(self) -> float:
        """Current speed [m/s]."""
        if self.jaywalker and (not self.crossing or self.yielding > 0):
            return 0.0
        return self.walk_speed

    def ahead(self, distance: float) -> np.ndarray:
        """Plan position ``(2,)`` [m] ``distance`` metres further along its walking direction."""
        s = min(max(float(self.s + self.direction * distance), 0.0), self.length)
        return np.array(interp_at(s, self._s_list, self._x_list, self._y_list))


@dataclass(frozen=True)
class EgoBody:
    """The ego's footprint as the walkers see it: plan centre ``(2,)`` [m], yaw [rad], size [m]."""

    centre: np.ndarray
    yaw: float
    length: float
    width: float

    def contains(self, xy: np.ndarray, margin: float) -> bool:
        """Whether plan point ``xy`` [m] lies within the footprint grown by ``margin`` [m]."""
        rel = np.asarray(xy, float) - self.centre
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        along, across = c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]
        return abs(along) <= self.length / 2 + margin and abs(across) <= self.width / 2 + margin


def crest_crossings(town: Town, route_lanes: list, rng: np.random.Generator, count: int) -> list:
    """Up to ``count`` crossing points ``(road_id, s_on_centreline)`` on the route's roads.

    Points just past a crest (6-14 m beyond a local height maximum, in the direction of travel)
    come first; the rest are random mid-block points of the route's roads.
    """
    picks: list[tuple[int, float]] = []
    for key in route_lanes:
        rid = town.road_of_lane.get(key)
        if rid is None:
            continue
        road = town.roads[rid]
        line = road.centreline
        forward = key in road.forward
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
        z = town.terrain.height(line[:, 0], line[:, 1])
        if not forward:
            z = z[::-1]
        # Local maxima over a +-15 m window, away from the junctions; on a street grid the crest
        # of a block that descends is its first table's edge, where the centreline starts.
        first = 0 if town.config.relief in STREET_RELIEFS else 15
        for i in range(first, len(z) - 15):
            climbed = z[i] > z[i - 15] + 0.05 if i >= 15 else z[i] > z[i + 15] + 0.05
            if z[i] >= z[max(i - 15, 0) : i + 16].max() and climbed:
                past = s[i] + rng.uniform(6.0, 14.0)
                if past < s[-1] - 10.0:
                    picks.append((rid, past if forward else s[-1] - past))
                break
    rng.shuffle(picks)
    picks = picks[:count]
    route_roads = [town.road_of_lane[k] for k in route_lanes if k in town.road_of_lane]
    while len(picks) < count and route_roads:
        rid = route_roads[rng.integers(len(route_roads))]
        length = float(np.linalg.norm(np.diff(town.roads[rid].centreline, axis=0), axis=1).sum())
        picks.append((rid, float(rng.uniform(12.0, max(13.0, length - 12.0)))))
    return picks


class Crowd:
    """All pedestrians of an episode.

    Args:
        town: the town they walk in.
        rng: randomness for placement and timing.
        num_walkers: sidewalk walkers.
        crossings: ``(road_id, s)`` crossing points of the jaywalkers.
        first_id: actor id of the first pedestrian.
    """

    def __init__(
        self,
        town: Town,
        rng: np.random.Generator,
        num_walkers: int,
        crossings: list[tuple[int, float]],
        first_id: int,
    ) -> None:
        self.rng = rng
        self.people: list[Pedestrian] = []
        for _ in range(num_walkers):
            path = town.sidewalks[rng.integers(len(town.sidewalks))]
            p = Pedestrian(
                first_id + len(self.people),
                False,
                path,
                0.0,
                float(rng.choice([-1.0, 1.0])),
                float(rng.uniform(0.9, 1.5)),
            )
            p.s = float(rng.uniform(0, p.length))
            self.people.append(p)
        half = town.config.road_half_width + SIDEWALK_WIDTH / 2
        for rid, s in crossings:
            line = town.roads[rid].centreline
            cs = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
            c = np.array([np.interp(s, cs, line[:, 0]), np.interp(s, cs, line[:, 1])])
            i = int(np.clip(np.searchsorted(cs, s), 1, len(line) - 1))
            d = line[i] - line[i - 1]
            left = np.array([-d[1], d[0]]) / np.linalg.norm(d)
            side = float(rng.choice([-1.0, 1.0]))
            path = np.stack([c + side * half * left, c - side * half * left])
            p = Pedestrian(
                first_id + len(self.people),
                True,
                path,
                0.0,
                1.0,
                float(rng.uniform(1.2, 1.7)),
                wait_until=float(rng.uniform(*JAYWALK_COOLDOWN)),
                trigger_distance=float(rng.uniform(*TRIGGER_DISTANCE)),
            )
            self.people.append(p)

    def step(self, dt: float, time: float, ego: EgoBody) -> None:
        """Advance every pedestrian by ``dt`` [s]; the ego triggers jaywalkers and is yielded to."""
        ego_xy = ego.centre
        for p in self.people:
            if not p.jaywalker:
                p.s += p.direction * p.walk_speed * dt
                if p.s < 0 or p.s > p.length:
                    p.direction *= -1.0
                    p.s = float(np.clip(p.s, 0.0, p.length))
                continue
            if not p.crossing:
                gap = np.linalg.norm(p.position() - ego_xy)
                timer = time >= p.wait_until and gap > LOOK_DISTANCE
                if timer or (p.armed and gap < p.trigger_distance):
                    p.crossing = True
                continue
            if self._yields(p, ego, dt):
                continue
            p.s += p.direction * p.walk_speed * dt
            if p.s >= p.length or p.s <= 0.0:
                p.s = float(np.clip(p.s, 0.0, p.length))
                p.direction *= -1.0
                p.crossing = False
                p.wait_until = (
                    time + float(self.rng.uniform(*JAYWALK_COOLDOWN)) if p.repeat else np.inf
                )
                p.armed = False  # the ego triggers one crossing; later ones follow the timer

    @staticmethod
    def _yields(p: Pedestrian, ego: EgoBody, dt: float) -> bool:
        """Whether crossing walker ``p`` waits this step for the ego's body in its way.

        It waits while a point of its next :data:`YIELD_LOOKAHEAD` seconds of walking (its own
        half-length ahead of its centre included) lies within the ego's footprint grown by
        :data:`YIELD_MARGIN`; after :data:`YIELD_PATIENCE` seconds it turns back.
        """
        reach = p.walk_speed * YIELD_LOOKAHEAD + PEDESTRIAN_SIZE[0] / 2
        steps = np.linspace(0.0, reach, 5)[1:]
        if not any(ego.contains(p.ahead(d), YIELD_MARGIN) for d in steps):
            p.yielding = 0.0
            return False
        p.yielding += dt
        if p.yielding >= YIELD_PATIENCE:
            p.direction *= -1.0  # back to the kerb it came from
            p.yielding = 0.0
            return False
        return True

    def positions(self) -> np.ndarray:
        """Plan positions ``(N, 2)`` [m]."""
        if not self.people:
            return np.zeros((0, 2))
        return np.stack([p.position() for p in self.people])
