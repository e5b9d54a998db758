"""Where scenario events happen on a route, and their random draws (:mod:`nmr_env.events`).

Positions are route arc lengths [m] (:class:`nmr_env.route.Route`); plan positions are the world
frame's (x, y) [m]. Planning reads the town and the route only, never the actors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nmr_env.event_kinds import MIDBLOCK_KINDS
from nmr_env.route import START_OFFSET, Route
from nmr_env.town import LaneKey, Town

FIRST_EVENT = 70.0  # [m] of route before the first event point (the ego is at speed)
END_MARGIN = 40.0  # [m] no event point this close to the route's end
MIN_SEPARATION = 60.0  # [m] between two event points
WALKER_ETA = (2.6, 3.4)  # [s] the ego's time to the walker's line when it steps out
WALKER_SPEED = (1.2, 1.6)  # [m/s]
LEAD_GAP = 28.0  # [m] the leader appears this far before the event point (centre)
LEAD_DECEL = (5.5, 7.0)  # [m/s²] the leader's hard braking
CUT_IN_ETA = (2.0, 2.6)  # [s] the ego's time to the parked car when it pulls out
ONCOMING_SPEED = (8.0, 10.0)  # [m/s] the give-way event's oncoming car
RUNNER_SPEED = (7.0, 9.0)  # [m/s] the red-light runner
MEET_OFFSET = (-0.8, 0.6)  # [s] the actor's arrival at the conflict point less the ego's
BLOCK_LENGTH = 90.0  # [m] the shortest block with a stalled car (room to see, stop and pass)
PASS_AFTER = {  # [m] the event is passed when the ego's front is this far past its point
    "walker": 3.0,
    "lead_brake": 10.0,
    "blocked_lane": 10.0,
    "cut_in": 20.0,
}  # fmt: skip (junction events: the connector's end plus JUNCTION_PASS)
JUNCTION_PASS = 5.0  # [m]


@dataclass(frozen=True)
class RouteSpan:
    """One lane of the route: its key and its arc range ``[s0, s1]`` on the route [m]."""

    key: LaneKey
    s0: float
    s1: float
    road: bool


def route_spans(town: Town, route: Route) -> list[RouteSpan]:
    """The route's lanes with their arc ranges (the first starts ``START_OFFSET`` behind 0)."""
    out, s = [], -START_OFFSET
    for key in route.lanes:
        length = town.lane(key).length
        out.append(RouteSpan(key, s, s + length, key in town.road_of_lane))
        s += length
    return out


def polyline_crossing(a: np.ndarray, b: np.ndarray) -> tuple[float, float] | None:
    """Arc lengths ``(s_a, s_b)`` [m] of the first crossing of plan polylines ``a``, ``b``."""
    sa = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(a, axis=0), axis=1))])
    sb = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(b, axis=0), axis=1))])
    p, r = a[:-1], np.diff(a, axis=0)
    q, s = b[:-1], np.diff(b, axis=0)
    cross = r[:, None, 0] * s[None, :, 1] - r[:, None, 1] * s[None, :, 0]
    qp = q[None] - p[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[None, :, 1] - qp[..., 1] * s[None, :, 0]) / cross
        u = (qp[..., 0] * r[:, None, 1] - qp[..., 1] * r[:, None, 0]) / cross
    hit = (np.abs(cross) > 1e-9) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    if not hit.any():
        return None
    i, j = np.argwhere(hit)[0]
    return float(sa[i] + t[i, j] * (sa[i + 1] - sa[i])), float(
        sb[j] + u[i, j] * (sb[j + 1] - sb[j])
    )


def _turn(town: Town, key: LaneKey) -> float:
    """Heading change [rad] along lane ``key`` (positive: a left turn)."""
    lane = town.lane(key)
    return float(np.angle(np.exp(1j * (lane.heading_at(lane.length) - lane.heading_at(0.0)))))


def _straightest(town: Town, key: LaneKey) -> LaneKey | None:
    """The connector out of road lane ``key`` that turns least."""
    options = town.successors.get(key, [])
    return min(options, key=lambda k: abs(_turn(town, k))) if options else None


@dataclass(frozen=True)
class Conflict:
    """Where another approach's straight path crosses the ego's connector in a junction.

    Attributes:
        lane: the other approach's road lane (its vehicles come from there).
        connector: its straightest connector.
        s_ego: arc of the crossing along the ego's connector [m].
        s_other: arc of the crossing along the other's connector [m].
    """

    lane: LaneKey
    connector: LaneKey
    s_ego: float
    s_other: float


def conflicts(town: Town, approach_lane: LaneKey, connector: LaneKey, relative: tuple) -> list:
    """Other approaches of the junction whose straight paths cross the ego's ``connector``.

    ``relative`` bounds their heading relative to the ego's approach, ``(low, high)`` [rad] of
    its absolute value (opposite: near π; cross streets: near π/2).
    """
    aid = town.approach_of_lane.get(approach_lane)
    if aid is None:
        return []
    mine = town.approaches[aid]
    path = town.lane(connector).points
    out = []
    for ap in town.approaches:
        if ap.junction != mine.junction or ap.approach_id == aid:
            continue
        rel = abs(float(np.angle(np.exp(1j * (ap.heading - mine.heading)))))
        if not relative[0] <= rel <= relative[1]:
            continue
        for lane in ap.lane_keys:
            other = _straightest(town, lane)
            if other is None:
                continue
            hit = polyline_crossing(path, town.lane(other).points)
            if hit is not None:
                out.append(Conflict(lane, other, *hit))
    return out


@dataclass
class Event:
    """One scenario event of an episode.

    Attributes:
        kind: one of :data:`EVENT_KINDS`.
        s: its point on the route [m] (mid-block events: where it happens; junction events: the
            stop line).
        actor_id: its actor's id.
        end_s: the ego's front must get past this route arc [m] to pass it.
        draw: its random parameters (speeds, times, offsets), drawn at planning.
        span: the route lane it happens on (junction events: the connector).
        conflict: a junction event's crossing path (the one staged).
        options: a junction event's candidate crossing paths, in the order they are tried.
        state: ``pending``, ``active``, ``passed``, ``failed``, ``skipped`` or ``not_reached``.
        staged_at: simulation time of its staging [s].
        reason: what failed it (an infraction kind or an end reason).
        phase: its actor's script phase (``wait``, ``go``, ``done``).
    """

    kind: str
    s: float
    actor_id: int
    end_s: float
    draw: dict
    span: RouteSpan
    conflict: Conflict | None = None
    options: list = field(default_factory=list)
    state: str = "pending"
    staged_at: float = float("nan")
    reason: str = ""
    phase: str = "wait"

    def outcome(self) -> dict:
        """The JSON record of the event."""
        return {"kind": self.kind, "s": self.s, "state": self.state, "reason": self.reason,
                "staged_at": self.staged_at}  # fmt: skip


def _descends_from_crest(town: Town, key: LaneKey) -> bool:
    lane = town.lane(key)
    a, b = lane.position(2.0, 0.0), lane.position(min(22.0, lane.length), 0.0)
    return float(town.terrain.height(*a)) > float(town.terrain.height(*b)) + 0.5


def _midblock_point(town: Town, span: RouteSpan, kind: str, rng, lo: float, hi: float):
    length = span.s1 - span.s0
    if not span.road or length < (BLOCK_LENGTH if kind == "blocked_lane" else 50.0):
        return None
    if kind == "walker":
        if _descends_from_crest(town, span.key):
            s = span.s0 + rng.uniform(6.0, 14.0)
        else:
            s = rng.uniform(span.s0 + 12.0, span.s1 - 15.0)
    else:
        first = span.s0 + {"lead_brake": LEAD_GAP + 6.0, "blocked_lane": 40.0}.get(kind, 25.0)
        last = span.s1 - (25.0 if kind != "cut_in" else 30.0)
        if last <= first:
            return None
        s = rng.uniform(first, last)
    return s if lo <= s <= hi and s >= FIRST_EVENT else None


def _junction_point(town: Town, spans: list[RouteSpan], i: int, kind: str, rng, lo, hi):
    span = spans[i]
    if span.road or i == 0 or not lo <= span.s0 <= hi or span.s0 < FIRST_EVENT:
        return None
    approach = spans[i - 1].key
    if town.approach_of_lane.get(approach) is None:
        return None
    if kind == "give_way":
        if _turn(town, span.key) < np.radians(45.0):
            return None
        found = conflicts(town, approach, span.key, (np.radians(150.0), np.pi))
    else:
        found = conflicts(town, approach, span.key, (np.radians(60.0), np.radians(120.0)))
    found = [c for c in found if town.lane(c.lane).length > 25.0]
    if not found:
        return None
    return span.s0, [found[j] for j in rng.permutation(len(found))]


def plan_events(
    town: Town, route: Route, rng: np.random.Generator, spacing: float, kinds: tuple[str, ...]
) -> list[Event]:
    """Event points along ``route``: one per ``spacing`` [m] on average, kinds in turn.

    The kinds come in shuffled rounds (every kind once per round); each point takes the first
    kind of the round that has a place within ±40 % of ``spacing`` of it, the nearest such
    place. Actor ids are left at -1 (:func:`build_events` assigns them).
    """
    spans = route_spans(town, route)
    events: list[Event] = []
    queue: list[str] = []
    target = max(FIRST_EVENT, 0.6 * spacing)
    while target < route.length - END_MARGIN:
        if not queue:
            queue = [kinds[j] for j in rng.permutation(len(kinds))]
        lo = max(target - 0.4 * spacing, (events[-1].s + MIN_SEPARATION) if events else 0.0)
        hi = min(target + 0.4 * spacing, route.length - END_MARGIN)
        picked = None
        for kind in queue:
            options = []
            for i, span in enumerate(spans):
                if kind in MIDBLOCK_KINDS:
                    s = _midblock_point(town, span, kind, rng, lo, hi)
                    if s is not None:
                        options.append((abs(s - target), s, span, None))
                else:
                    hit = _junction_point(town, spans, i, kind, rng, lo, hi)
                    if hit is not None:
                        options.append((abs(hit[0] - target), hit[0], span, hit[1]))
            if options:
                _, s, span, conflict = min(options, key=lambda o: o[0])
                picked = (kind, s, span, conflict)
                break
        if picked is not None:
            kind, s, span, conflict = picked
            queue.remove(kind)
            end = s + PASS_AFTER[kind] if conflict is None else span.s1 + JUNCTION_PASS
            draw = _draw(kind, rng)
            options = conflict or []
            first = options[0] if options else None
            events.append(Event(kind, float(s), -1, float(end), draw, span, first, options))
            target = s + spacing * rng.uniform(0.8, 1.2)
        else:
            target += 0.5 * spacing
    return events


def _draw(kind: str, rng: np.random.Generator) -> dict:
    if kind == "walker":
        return {"eta": rng.uniform(*WALKER_ETA), "speed": rng.uniform(*WALKER_SPEED)}
    if kind == "lead_brake":
        return {"decel": rng.uniform(*LEAD_DECEL)}
    if kind == "cut_in":
        return {"eta": rng.uniform(*CUT_IN_ETA)}
    if kind == "give_way":
        return {"speed": rng.uniform(*ONCOMING_SPEED), "meet": rng.uniform(*MEET_OFFSET)}
    if kind == "red_runner":
        return {"speed": rng.uniform(*RUNNER_SPEED), "meet": rng.uniform(*MEET_OFFSET)}
    return {}
