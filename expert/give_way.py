"""Giving way in junctions: vehicles whose path crosses the ego's connector ahead.

The ego's next junction connector (within :data:`LOOK_AHEAD` of its front) is crossed by the
connectors of other approaches; a vehicle on such an approach, or inside the junction on such a
connector, is forecast at constant speed along its lane. Where two connectors come closer than
:data:`ZONE_WIDTH` is their conflict zone; a vehicle is a hazard when its time in the zone (its
length included, at its speed) overlaps the ego's (timed by
:func:`nmr_env.timing.time_to_cover`, its length included) within :data:`GAP_TIME`. A vehicle that
can still stop comfortably at its red or yellow line (at :data:`STOP_DECEL`) and slows within
:data:`RUNNER_WATCH` of it is taken to stop; one that cannot, or does not slow, to run it. Where
the ego can no longer stop short of the zone but clears it first, it goes on. The ego then waits
at its stop line, or short of the zone once inside the junction. World frame, metres, route arcs
from the route's start.
"""

from __future__ import annotations

import numpy as np

from expert.hazards import Hazard
from nmr_env.event_plan import route_spans
from nmr_env.snapshot import ActorSnapshot, WorldSnapshot
from nmr_env.timing import time_to_cover
from nmr_env.town import LaneKey, Town, locate_lane

LOOK_AHEAD = 40.0  # [m] from the ego's front to the next connector's start
REACH = 70.0  # [m] vehicles farther than this from the ego are not forecast
ZONE_WIDTH = 3.0  # [m] two connectors closer than this (two half widths, a margin) conflict
GAP_TIME = 1.0  # [s] kept between the ego's time in the crossing and another's
STOP_DECEL = 3.5  # [m/s²] a vehicle that can stop at this before its red line will
ZONE_STOP = 1.5  # [m] inside the junction the ego waits this far short of the conflict zone
SLOWING = 0.03  # [m/s] a speed drop over one control step (0.3 m/s²) that shows braking
RUNNER_WATCH = 30.0  # [m] a vehicle this close to its red line that does not slow runs it
HARD_DECEL = 6.0  # [m/s²] the braking the ego can count on to stop short of a zone
YIELDING_SPEED = 2.0  # [m/s] slower than this before its line, a vehicle is taken to wait
LINE_GAP = 3.0  # [m] the IDM's standstill gap for a vehicle hazard (puts the front at the line)


def junction_of(key: LaneKey) -> str:
    """The junction a connector ``key`` lies in (its start node ``'A>J|'`` names it)."""
    return key[0].split(">")[-1].rstrip("|")


def _paths(town: Town, key: LaneKey, s: float) -> list[tuple[LaneKey, float]]:
    """Connectors a vehicle at arc ``s`` of lane ``key`` may take: ``(connector, offset)``.

    ``offset`` [m] is its distance to the connector's start (negative: it is on it).
    """
    if key in town.road_of_lane:
        return [(c, town.lane(key).length - s) for c in town.successors.get(key, [])]
    return [(key, -s)]


def conflict_zone(town: Town, mine: LaneKey, other: LaneKey) -> tuple | None:
    """Where connectors ``mine`` and ``other`` come closer than two half widths plus a margin.

    ``(entry, exit)`` arcs [m] along ``mine`` and along ``other``: each connector's span within
    :data:`ZONE_WIDTH` of the other's centreline; ``None`` if they never come that close.
    Cached per town and pair (the geometry is fixed).
    """
    key = (town.seed, town.config, mine, other)
    if key not in _ZONES:
        a, b = town.lane(mine), town.lane(other)
        d = np.linalg.norm(a.points[:, None, :] - b.points[None], axis=2)
        near_a, near_b = d.min(axis=1) < ZONE_WIDTH, d.min(axis=0) < ZONE_WIDTH
        if not near_a.any():
            _ZONES[key] = None
        else:
            ia, ib = np.flatnonzero(near_a), np.flatnonzero(near_b)
            _ZONES[key] = ((float(a.s[ia[0]]), float(a.s[ia[-1]])),
                           (float(b.s[ib[0]]), float(b.s[ib[-1]])))  # fmt: skip
    return _ZONES[key]


_ZONES: dict = {}


def junction_hazards(
    snap: WorldSnapshot,
    actors: tuple[ActorSnapshot, ...],
    spans=None,
    right_of_way=(),
    previous: dict[int, float] | None = None,
) -> list[Hazard]:
    """Hazards of vehicles that would meet the ego where their paths cross its next connector.

    ``right_of_way``: ids of vehicles that go whatever their light shows (a permissive green);
    ``previous``: each vehicle's speed one control step ago [m/s], to tell one that slows for
    its red line from one that runs it.
    """
    town, ego = snap.town, snap.ego
    front = snap.route_progress + ego.size[0] / 2
    spans = spans if spans is not None else route_spans(town, snap.route)
    span = next((sp for sp in spans if not sp.road and sp.s1 > front), None)
    if span is None or span.s0 - front > LOOK_AHEAD:
        return []
    out = []
    for a in actors:
        if a.kind != "vehicle" or np.hypot(*(a.position[:2] - ego.position[:2])) > REACH:
            continue
        loc = locate_lane(town, np.asarray(a.position[:2]), a.yaw)
        if loc is None or loc[0] == span.key:
            continue
        if _comes(snap, a, loc, a.actor_id in right_of_way, (previous or {}).get(a.actor_id)):
            out += _meetings(snap, a, loc, span, front)
    return out


def _comes(snap: WorldSnapshot, a: ActorSnapshot, loc, permitted: bool, before) -> bool:
    """Whether vehicle ``a`` at lane location ``loc`` is taken to enter its junction.

    Not when it stands, creeps to its line, or slows for its red line in time (unless
    ``permitted``); ``before`` is its speed one control step ago [m/s] (``None``: unknown).
    """
    town = snap.town
    key, s_a, _ = loc
    speed = float(np.linalg.norm(a.velocity[:2]))
    if speed < 0.5 or (speed < YIELDING_SPEED and key in town.road_of_lane):
        return False  # it waits or creeps to its line (one in the ego's path: an actor hazard)
    if key not in town.road_of_lane or permitted:
        return True
    to_line = town.lane(key).length - s_a - a.size[0] / 2
    aid = town.approach_of_lane.get(key)
    stops = aid is not None and snap.lights[aid].state != "green"
    slowing = (speed if before is None else before) - speed > SLOWING
    running = to_line < RUNNER_WATCH and not slowing
    return not (stops and speed**2 / (2 * STOP_DECEL) < to_line - 0.5 and not running)


def _meetings(snap: WorldSnapshot, a: ActorSnapshot, loc, span, front: float) -> list[Hazard]:
    """The hazards of vehicle ``a`` in the conflict zones of the ego's connector ``span``."""
    town, ego = snap.town, snap.ego
    key, s_a, _ = loc
    v_o = max(float(np.linalg.norm(a.velocity[:2])), 0.5)
    out = []
    for conn, offset in _paths(town, key, s_a):
        if junction_of(conn) != junction_of(span.key) or conn == span.key:
            continue
        zone = conflict_zone(town, span.key, conn)
        if zone is None:
            continue
        (e_in, e_out), (o_in, o_out) = zone
        half = a.size[0] / 2
        if offset + o_out + half < 0:
            continue  # it has left the zone
        d_in = span.s0 + e_in - front  # the ego's front to the zone [m]
        if d_in < 0.5:
            continue  # the ego is in the zone: it clears it
        t_o_in = max(offset + o_in - half, 0.0) / v_o
        t_o_out = (offset + o_out + half) / v_o
        t_e_in = time_to_cover(d_in, ego.speed)
        t_e_out = time_to_cover(span.s0 + e_out - front + ego.size[0], ego.speed)
        can_stop = ego.speed**2 / (2 * HARD_DECEL) < d_in - ZONE_STOP
        if not can_stop and t_e_out + GAP_TIME < t_o_in:
            continue  # too late to stop short of the zone, early enough to clear it
        if t_e_in < t_o_out + GAP_TIME and t_o_in < t_e_out + GAP_TIME:
            stop = span.s0 - front if front < span.s0 else d_in - ZONE_STOP
            out.append(Hazard(max(stop, 0.0) + LINE_GAP, 0.0, "vehicle"))
    return out
