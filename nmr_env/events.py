"""Scenario events on a route: staged situations a careful driver must handle (Bench2Drive's).

Events are planned at reset along the ego's route, one every ``event_spacing`` metres on
average (:func:`plan_events`), each at the place its kind needs; their actors are created then
(bodies under the ground, out of every list) and staged when the ego comes near. Positions are
route arc lengths [m] (:class:`nmr_env.route.Route`); the ego's front is its progress plus half
its length. The kinds (:data:`EVENT_KINDS`):

* ``walker``: a pedestrian waits on the kerb-side sidewalk, just past a crest where the block
  descends from one, and steps into the lane when the ego is :data:`WALKER_ETA` seconds away
  (emergency brake);
* ``lead_brake``: a car appears 22 m ahead in the ego's lane at its speed and brakes at
  :data:`LEAD_DECEL` to a stop at the event point, then drives on;
* ``blocked_lane``: a stalled car stands in the ego's lane mid-block for good, at least
  :data:`BLOCK_AHEAD` ahead of the ego and before any car ahead of it on the block; on a road
  with one lane each way it is passed through the opposite lane (overtake);
* ``give_way``: at a junction where the route turns left, the opposite approach shares the
  ego's green (a permissive turn: :func:`permissive_plan`) and an oncoming car is timed to meet
  the ego in the junction;
* ``cut_in``: a car parked at the kerb pulls out into the lane :data:`CUT_IN_ETA` seconds
  ahead of the ego (merging);
* ``red_runner``: a cross-street car ignores its red light, timed to meet the ego in the
  junction on the ego's green.

Every spawn rule leaves a careful driver the time to react from the moment a camera could see
the actor (the timing constants below); the event actors do not yield to the ego. An event is
``passed`` when the ego's front gets past its end without an infraction from its staging on,
``failed`` when an infraction or the episode's end comes first, ``skipped`` when it could not
be staged (its lane was occupied) and ``not_reached`` when the episode ended before it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nmr_env.lights import SignalPlan
from nmr_env.pedestrians import Pedestrian
from nmr_env.route import START_OFFSET, Route
from nmr_env.town import LANE_WIDTH, SIDEWALK_WIDTH, LaneKey, Town
from nmr_env.traffic import TrafficVehicle

#: The scenario kinds, in the order the issue names them.
EVENT_KINDS = ("walker", "lead_brake", "blocked_lane", "give_way", "cut_in", "red_runner")
MIDBLOCK_KINDS = ("walker", "lead_brake", "blocked_lane", "cut_in")
FIRST_EVENT = 70.0  # [m] of route before the first event point (the ego is at speed)
END_MARGIN = 40.0  # [m] no event point this close to the route's end
MIN_SEPARATION = 60.0  # [m] between two event points
WALKER_ETA = (2.6, 3.4)  # [s] the ego's time to the walker's line when it steps out
WALKER_SPEED = (1.2, 1.6)  # [m/s]
LEAD_GAP = 28.0  # [m] the leader appears this far before the event point (centre)
LEAD_DECEL = (5.5, 7.0)  # [m/s²] the leader's hard braking
LEAD_HOLD = 2.5  # [s] the leader stands still before it drives on
CUT_IN_ETA = (2.0, 2.6)  # [s] the ego's time to the parked car when it pulls out
CUT_IN_SPEED = 8.5  # [m/s] the merging car's free speed
ONCOMING_SPEED = (8.0, 10.0)  # [m/s] the give-way event's oncoming car
RUNNER_SPEED = (7.0, 9.0)  # [m/s] the red-light runner
MEET_OFFSET = (-0.8, 0.6)  # [s] the actor's arrival at the conflict point less the ego's
STAGE_AHEAD = {  # [m] the ego's front this far before the event point stages it
    "walker": 70.0, "lead_brake": 55.0, "blocked_lane": 80.0, "cut_in": 70.0,
    "give_way": 50.0, "red_runner": 45.0,
}  # fmt: skip
BLOCK_AHEAD = 28.0  # [m] the stalled car appears at least this far ahead of the ego's front
BLOCK_LENGTH = 90.0  # [m] the shortest block with a stalled car (room to see, stop and pass)
STAGE_LATEST = 25.0  # [m] give up staging a mid-block event when the ego's front is this close
JUNCTION_LATEST = -2.0  # [m] and a junction event once its front is this far past the line
PASS_AFTER = {  # [m] the event is passed when the ego's front is this far past its point
    "walker": 3.0,
    "lead_brake": 10.0,
    "blocked_lane": 10.0,
    "cut_in": 20.0,
}  # fmt: skip (junction events: the connector's end plus JUNCTION_PASS)
JUNCTION_PASS = 5.0  # [m]
PARK_OFFSET = 1.15  # [m] a parked car's centre beyond the lane's kerb-side edge, plus half width
EVENT_COLOUR = (0.95, 0.55, 0.05, 1.0)  # the event vehicles' paint (orange)
WALKER_COLOUR = (0.9, 0.45, 0.15, 1.0)  # as every pedestrian's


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


@dataclass
class VehicleScript:
    """What makes an event vehicle differ from traffic (read by :class:`nmr_env.traffic.Traffic`).

    Attributes:
        kind: its event's kind.
        stalled: it stands still for good.
        parked: it stands at its lateral offset until released.
        brake_at: ``(lane, s)`` [m] where it brakes hard (a leader), or ``None``.
        decel: that braking [m/s²].
        hold_until: it stands still until this time once stopped [s].
        ignores_lights: it drives through red lights.
        ignores_ego: it does not brake for the ego.
        braking: it is braking now.
        lateral_rate: a merging car's sideways speed [m/s] (left positive).
    """

    kind: str
    stalled: bool = False
    parked: bool = False
    brake_at: tuple[LaneKey, float] | None = None
    decel: float = 0.0
    hold_until: float = float("inf")
    ignores_lights: bool = False
    ignores_ego: bool = False
    braking: bool = False
    lateral_rate: float = 0.0

    def acceleration(self, v: TrafficVehicle, time: float, idm: float) -> float | None:
        """Its acceleration [m/s²] given the IDM's ``idm``; ``None``: it stands still."""
        if self.stalled or self.parked:
            return None
        if self.brake_at is not None and not self.braking and v.lane == self.brake_at[0]:
            if v.s >= self.brake_at[1]:
                self.braking = True
        if self.braking:
            if v.speed > 0.0:
                return min(-self.decel, idm)
            if self.hold_until == float("inf"):
                self.hold_until = time + LEAD_HOLD
            if time < self.hold_until:
                return None
            self.braking, self.brake_at = False, None
        return idm


@dataclass
class Events:
    """The scenario events of one episode and their actors.

    Attributes:
        events: the planned events, in route order.
        vehicles: each vehicle event's car (``None`` for a walker), by event index.
        walkers: each walker event's pedestrian, by event index.
        vehicle_ids: the ids of every event car.
    """

    events: list[Event] = field(default_factory=list)
    vehicles: dict[int, TrafficVehicle] = field(default_factory=dict)
    walkers: dict[int, Pedestrian] = field(default_factory=dict)

    @property
    def vehicle_ids(self) -> set[int]:
        """Actor ids of the event cars."""
        return {v.actor_id for v in self.vehicles.values()}

    def bodies(self) -> list[tuple[int, tuple, tuple]]:
        """``(actor_id, size, rgba)`` of every event actor, for the scene's bodies."""
        from nmr_env.pedestrians import PEDESTRIAN_SIZE

        out = [(v.actor_id, v.size, v.colour) for v in self.vehicles.values()]
        return out + [(w.actor_id, PEDESTRIAN_SIZE, WALKER_COLOUR) for w in self.walkers.values()]

    def outcomes(self) -> list[dict]:
        """Every event's record (:meth:`Event.outcome`)."""
        return [e.outcome() for e in self.events]

    # -- staging ------------------------------------------------------------------------
    def stage(self, env, front: float) -> None:
        """Stage the events the ego's ``front`` [m of route] has come near; release actors."""
        for k, e in enumerate(self.events):
            if e.state == "pending" and front >= e.s - STAGE_AHEAD[e.kind]:
                latest = STAGE_LATEST if e.kind in MIDBLOCK_KINDS else JUNCTION_LATEST
                if e.kind == "blocked_lane":  # it may move down its block (_stage_blocked)
                    late = front >= e.span.s1 - 25.0 - BLOCK_AHEAD
                else:
                    late = front >= e.s - latest
                if late:
                    e.state = "skipped"
                elif _STAGE[e.kind](self, k, e, env, front):
                    e.state, e.staged_at = "active", float(env.time)
            elif e.state == "active" and e.phase == "wait":
                _RELEASE.get(e.kind, _no_release)(self, k, e, env, front)

    def update(self, front: float, infractions: list, end_reason: str | None) -> None:
        """Outcomes after a step: the ego's ``front`` [m], the step's infractions and end.

        An event car whose event is over drives on as traffic: it obeys lights and the ego
        again (a stalled car stays stalled).
        """
        for k, e in enumerate(self.events):
            if e.state == "active":
                if infractions:
                    e.state, e.reason = "failed", infractions[0].kind
                elif front >= e.end_s:
                    e.state = "passed"
                elif end_reason is not None:
                    e.state, e.reason = "failed", end_reason
                car = self.vehicles.get(k)
                if e.state != "active" and car is not None and car.script is not None:
                    car.script.ignores_ego = car.script.ignores_lights = False
            if end_reason is not None and e.state == "pending":
                e.state = "not_reached"


def _lane_clear(env, key: LaneKey, lo: float, hi: float, skip: int = -99) -> bool:
    """Whether no vehicle's centre lies on lane ``key`` between ``lo`` and ``hi`` [m]."""
    return not any(v.lane == key and lo <= v.s <= hi and v.actor_id != skip
                   for v in env.traffic.vehicles)  # fmt: skip


def _on_route(env) -> list[tuple[TrafficVehicle, float]]:
    """Vehicles on a lane of the route, each with the route arc where its lane starts [m]."""
    spans = {sp.key: sp.s0 for sp in route_spans(env.town, env.route)}
    return [(v, spans[v.lane]) for v in env.traffic.vehicles if v.lane in spans]


def _place(env, v: TrafficVehicle, key: LaneKey, s: float, speed: float, plan: list) -> None:
    v.lane, v.s, v.speed, v.plan = key, float(s), float(speed), list(plan)
    env.traffic.vehicles.append(v)


def _rest_of_route(env, span: RouteSpan) -> list[LaneKey]:
    lanes = list(env.route.lanes)
    return lanes[lanes.index(span.key) + 1 :]


def _stage_walker(ev: Events, k: int, e: Event, env, front: float) -> bool:
    ev.walkers[k].s = 0.0
    env.crowd.people.append(ev.walkers[k])
    return True


def _release_walker(ev: Events, k: int, e: Event, env, front: float) -> None:
    v = max(env.ego.speed, 3.0)
    if e.s - front <= v * e.draw["eta"]:
        ev.walkers[k].crossing, e.phase = True, "go"


def _stage_lead(ev: Events, k: int, e: Event, env, front: float) -> bool:
    key, s_lane = e.span.key, e.s - e.span.s0
    spawn = max(s_lane - LEAD_GAP, 2.0)
    if spawn - (front - e.span.s0) < 8.0 or not _lane_clear(env, key, spawn - 10, s_lane + 15):
        return False
    v = ev.vehicles[k]
    v.script = VehicleScript("lead_brake", brake_at=(key, s_lane), decel=e.draw["decel"])
    _place(env, v, key, spawn, max(env.ego.speed, 6.0), _rest_of_route(env, e.span)[:3])
    e.phase = "go"
    return True


def _stage_blocked(ev: Events, k: int, e: Event, env, front: float) -> bool:
    # the ego is first behind it: on its block (no car can come between), before any car ahead
    if front < e.span.s0 + 2.0:
        return False
    v = ev.vehicles[k]
    ahead = [sp_s0 + u.s - u.length / 2 for u, sp_s0 in _on_route(env) if sp_s0 + u.s > front]
    last = min([e.span.s1 - 25.0, *(a - 6.0 - v.length / 2 for a in ahead)])
    first = front + BLOCK_AHEAD
    if last < first:
        return False
    e.s = float(min(max(e.s, first), last))
    e.end_s = e.s + PASS_AFTER["blocked_lane"]
    v.script = VehicleScript("blocked_lane", stalled=True)
    _place(env, v, e.span.key, e.s - e.span.s0, 0.0, [])
    e.phase = "go"
    return True


def _kerb_offset(env, key: LaneKey) -> float:
    """Lateral offset [m] (negative: right) of a parked car's centre beside lane ``key``."""
    k = key[2]
    return -((k + 0.5) * LANE_WIDTH + PARK_OFFSET)


def _stage_cut_in(ev: Events, k: int, e: Event, env, front: float) -> bool:
    key, s_lane = e.span.key, e.s - e.span.s0
    if not _lane_clear(env, key, front - e.span.s0, s_lane + 10):
        return False
    v = ev.vehicles[k]
    v.script = VehicleScript("cut_in", parked=True, ignores_ego=True)
    _place(env, v, key, s_lane, 0.0, _rest_of_route(env, e.span)[:3])
    v.lateral = _kerb_offset(env, key)
    return True


def _release_cut_in(ev: Events, k: int, e: Event, env, front: float) -> None:
    v = max(env.ego.speed, 3.0)
    car = ev.vehicles[k]
    if e.s - car.length / 2 - front <= v * e.draw["eta"]:
        car.script.parked, e.phase = False, "go"


def _meet_distance(env, e: Event, front: float, speed: float) -> float | None:
    """Distance [m] before the conflict point the actor starts so it meets the ego there."""
    from nmr_env.timing import time_to_cover

    c = e.conflict
    t_ego = time_to_cover(e.s + c.s_ego - front, env.ego.speed)
    d = speed * (t_ego + e.draw["meet"])
    lane_len = env.town.lane(c.lane).length
    before_line = d - c.s_other
    if before_line > lane_len - 3.0:
        return None  # the ego is too far off: wait
    return max(before_line, 4.0)


def _stage_junction(ev: Events, k: int, e: Event, env, front: float) -> bool:
    aid = env.town.approach_of_lane.get(_approach_lane(env, e))
    state, ttc = env._light_state[aid], env._light_ttc[aid]
    if state != 0 or ttc < (5.0 if e.kind == "give_way" else 3.0):
        return False
    speed = e.draw["speed"]
    for c in e.options:  # the first crossing path whose lane is clear
        e.conflict = c
        d = _meet_distance(env, e, front, speed)
        if d is None:
            continue
        lane_len = env.town.lane(c.lane).length
        s_lane = lane_len - d
        if _lane_clear(env, c.lane, s_lane - 12, lane_len):
            break
    else:
        return False
    v = ev.vehicles[k]
    v.desired_speed = speed
    v.script = VehicleScript(e.kind, ignores_lights=e.kind == "red_runner", ignores_ego=True)
    nxt = env.town.successors.get(c.connector, [])
    _place(env, v, c.lane, s_lane, speed, [c.connector, *nxt[:1]])
    e.phase = "go"
    return True


def _approach_lane(env, e: Event) -> LaneKey:
    lanes = list(env.route.lanes)
    return lanes[lanes.index(e.span.key) - 1]


def _no_release(*_) -> None:
    return None


_STAGE = {
    "walker": _stage_walker, "lead_brake": _stage_lead, "blocked_lane": _stage_blocked,
    "cut_in": _stage_cut_in, "give_way": _stage_junction, "red_runner": _stage_junction,
}  # fmt: skip
_RELEASE = {"walker": _release_walker, "cut_in": _release_cut_in}


# -- planning ---------------------------------------------------------------------------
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


def build_events(
    town: Town,
    route: Route,
    rng: np.random.Generator,
    spacing: float,
    kinds: tuple[str, ...],
    first_id: int,
) -> Events:
    """The episode's :class:`Events`, actors included (ids from ``first_id`` on)."""
    out = Events(plan_events(town, route, rng, spacing, kinds))
    half = town.config.road_half_width + SIDEWALK_WIDTH / 2
    next_id = first_id
    for k, e in enumerate(out.events):
        e.actor_id = next_id
        next_id += 1
        if e.kind == "walker":
            lane = town.lane(e.span.key)
            s_lane = e.s - e.span.s0
            # the kerb-side sidewalk to the far one, square to the lane
            kerb = lane.position(s_lane, -(e.span.key[2] + 0.5) * LANE_WIDTH - SIDEWALK_WIDTH / 2)
            heading = lane.heading_at(s_lane)
            left = np.array([-np.sin(heading), np.cos(heading)])
            path = np.stack([kerb, kerb + left * (2 * half)])
            out.walkers[k] = Pedestrian(
                e.actor_id, True, path, 0.0, 1.0, float(e.draw["speed"]), repeat=False
            )
            continue
        length = float(rng.uniform(4.3, 4.9))
        out.vehicles[k] = TrafficVehicle(
            actor_id=e.actor_id, lane=e.span.key, s=0.0, speed=0.0,
            desired_speed=CUT_IN_SPEED if e.kind == "cut_in" else 9.0,
            size=(length, 1.9, 1.5), colour=EVENT_COLOUR, next_decision=float("inf"),
        )  # fmt: skip
    return out


def permissive_plan(signals: SignalPlan, town: Town, events: list[Event]) -> SignalPlan:
    """``signals`` with each give-way junction's opposite approach green with the ego's."""
    slots = signals.slots.copy()
    for e in events:
        if e.kind == "give_way":
            for c in e.options:
                slots[town.approach_of_lane[c.lane]] = slots[_approach_of(town, e)]
    return SignalPlan(slots, signals.cycle, signals.offset)


def _approach_of(town: Town, e: Event) -> int:
    """The approach the ego enters a junction event's connector from."""
    for key, nxt in town.successors.items():
        if e.span.key in nxt and key in town.approach_of_lane:
            return town.approach_of_lane[key]
    raise KeyError(e.span.key)
