"""Giving way in junctions: vehicles whose path crosses the ego's connector ahead.

The ego's next junction connector (within :data:`LOOK_AHEAD` of its front) is crossed by the
connectors of other approaches; a vehicle on such an approach, or inside the junction on such a
connector, is forecast at constant speed along its lane. It is a hazard when its time in the
crossing (its length and the ego's width, plus :data:`CONFLICT_MARGIN`, at its speed) overlaps
the ego's (timed by :func:`nmr_env.timing.time_to_cover`) within :data:`GAP_TIME`. A vehicle that
can still stop comfortably at its red or yellow line (at :data:`STOP_DECEL`) is taken to stop;
one that cannot is taken to run it. The ego then waits at its stop line, or short of the
crossing once inside the junction. World frame, metres, route arcs from the route's start.
"""

from __future__ import annotations

import numpy as np

from expert.hazards import Hazard
from nmr_env.events import polyline_crossing, route_spans
from nmr_env.snapshot import ActorSnapshot, WorldSnapshot
from nmr_env.timing import time_to_cover
from nmr_env.town import LaneKey, Town, locate_lane

LOOK_AHEAD = 40.0  # [m] from the ego's front to the next connector's start
REACH = 70.0  # [m] vehicles farther than this from the ego are not forecast
CONFLICT_MARGIN = 1.5  # [m] added on each side of the crossing
GAP_TIME = 1.0  # [s] kept between the ego's time in the crossing and another's
STOP_DECEL = 3.5  # [m/s²] a vehicle that can stop at this before its red line will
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


def junction_hazards(
    snap: WorldSnapshot, actors: tuple[ActorSnapshot, ...], spans=None
) -> list[Hazard]:
    """Hazards of vehicles that would meet the ego where their paths cross its next connector."""
    town, ego = snap.town, snap.ego
    front = snap.route_progress + ego.size[0] / 2
    spans = spans if spans is not None else route_spans(town, snap.route)
    span = next((sp for sp in spans if not sp.road and sp.s1 > front), None)
    if span is None or span.s0 - front > LOOK_AHEAD:
        return []
    mine = span.key
    junction = junction_of(mine)
    pts = town.lane(mine).points
    out = []
    for a in actors:
        if a.kind != "vehicle" or np.hypot(*(a.position[:2] - ego.position[:2])) > REACH:
            continue
        loc = locate_lane(town, np.asarray(a.position[:2]), a.yaw)
        if loc is None or loc[0] == mine:
            continue
        key, s_a, _ = loc
        speed = float(np.linalg.norm(a.velocity[:2]))
        if speed < 0.5 or (speed < YIELDING_SPEED and key in town.road_of_lane):
            continue  # it waits or creeps to its line (one in the ego's path: an actor hazard)
        if key in town.road_of_lane:
            to_line = town.lane(key).length - s_a - a.size[0] / 2
            aid = town.approach_of_lane.get(key)
            stops = aid is not None and snap.lights[aid].state != "green"
            if (stops and speed**2 / (2 * STOP_DECEL) < to_line - 0.5):
                continue
        for conn, offset in _paths(town, key, s_a):
            if junction_of(conn) != junction or conn == mine:
                continue
            hit = polyline_crossing(pts, town.lane(conn).points)
            if hit is None:
                continue
            d_o = offset + hit[1]  # its centre to the crossing [m]
            reach = a.size[0] / 2 + ego.size[1] / 2 + CONFLICT_MARGIN
            if d_o < -reach:
                continue  # it has passed the crossing
            d_e = span.s0 + hit[0] - front  # the ego's front to the crossing [m]
            if d_e < CONFLICT_MARGIN:
                continue  # the ego is in the crossing: it clears it
            v_o = max(speed, 0.5)
            t_o_in, t_o_out = (d_o - reach) / v_o, (d_o + reach) / v_o
            t_e_in = time_to_cover(d_e - a.size[1] / 2 - CONFLICT_MARGIN, ego.speed)
            t_e_out = time_to_cover(d_e + ego.size[0] + a.size[1] / 2 + CONFLICT_MARGIN, ego.speed)
            if t_e_in < t_o_out + GAP_TIME and t_o_in < t_e_out + GAP_TIME:
                if front < span.s0:
                    gap = span.s0 - front + LINE_GAP
                else:
                    gap = d_e - a.size[1] / 2 - CONFLICT_MARGIN + LINE_GAP
                out.append(Hazard(max(min(gap, d_e), 0.0), 0.0, "vehicle"))
    return out
