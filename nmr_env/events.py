"""Scenario events on a route: staged situations a careful driver must handle (Bench2Drive's).

Events are planned at reset along the ego's route, one every ``event_spacing`` metres on
average (:func:`plan_events`), each at the place its kind needs; their actors are created then
(bodies under the ground, out of every list) and staged when the ego comes near. Positions are
route arc lengths [m] (:class:`nmr_env.route.Route`); the ego's front is its progress plus half
its length. The kinds (:data:`EVENT_KINDS`):

* ``walker``: a pedestrian waits on the kerb-side sidewalk, just past a crest where the block
  descends from one, and steps into the lane when the ego is :data:`WALKER_ETA` seconds away
  (emergency brake);
* ``lead_brake``: a car appears :data:`LEAD_SPAWN` ahead in the ego's lane at its speed (nobody
  between) and brakes at :data:`LEAD_DECEL` to a stop :data:`LEAD_GAP` further on, then drives
  on; where a car already drives ahead on the block, that car is the one that brakes;
* ``blocked_lane``: a stalled car stands in the ego's lane mid-block for good, at least
  :data:`BLOCK_AHEAD` ahead of the ego and before any car ahead of it on the block; on a road
  with one lane each way it is passed through the opposite lane (overtake);
* ``give_way``: at a junction where the route turns left, the opposite approach shares the
  ego's green (a permissive turn: :func:`permissive_plan`) and an oncoming car is timed to meet
  the ego in the junction;
* ``cut_in``: a car parked at the kerb pulls out into the lane :data:`CUT_IN_ETA` seconds
  ahead of the ego (merging), rolling at once and heeding no walker while it merges;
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

from nmr_env.event_kinds import MIDBLOCK_KINDS
from nmr_env.event_plan import (
    LEAD_GAP,
    PASS_AFTER,
    Event,
    RouteSpan,
    plan_events,
    route_spans,
)
from nmr_env.lights import SignalPlan
from nmr_env.pedestrians import Pedestrian
from nmr_env.route import Route
from nmr_env.town import LANE_WIDTH, SIDEWALK_WIDTH, LaneKey, Town
from nmr_env.traffic import TrafficVehicle

LEAD_HOLD = 2.5  # [s] the leader stands still before it drives on
LEAD_SPAWN = 24.0  # [m] the leader's centre appears this far ahead of the ego's front
LEAD_MIN_GAP = 14.0  # [m] a car ahead this far or more (centre to front) can be the leader
LEAD_BRAKE_AHEAD = 8.0  # [m] that car brakes this far beyond where it was
PULL_OUT_SPEED = 2.0  # [m/s] a merging car's speed as it starts to pull out
CUT_IN_SPEED = 8.5  # [m/s] the merging car's free speed
STAGE_AHEAD = {  # [m] the ego's front this far before the event point stages it
    "walker": 70.0, "lead_brake": 90.0, "blocked_lane": 80.0, "cut_in": 70.0,
    "give_way": 50.0, "red_runner": 45.0,
}  # fmt: skip
BLOCK_AHEAD = 28.0  # [m] the stalled car appears at least this far ahead of the ego's front
STAGE_LATEST = 25.0  # [m] give up staging a mid-block event when the ego's front is this close
JUNCTION_LATEST = -2.0  # [m] and a junction event once its front is this far past the line
PARK_OFFSET = 1.15  # [m] a parked car's centre beyond the lane's kerb-side edge, plus half width
EVENT_COLOUR = (0.95, 0.55, 0.05, 1.0)  # the event vehicles' paint (orange)
WALKER_COLOUR = (0.9, 0.45, 0.15, 1.0)  # as every pedestrian's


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
        spans: the route's lanes with their arc ranges (:func:`nmr_env.event_plan.route_spans`).
        vehicle_ids: the ids of every event car.
    """

    events: list[Event] = field(default_factory=list)
    vehicles: dict[int, TrafficVehicle] = field(default_factory=dict)
    walkers: dict[int, Pedestrian] = field(default_factory=dict)
    spans: list[RouteSpan] = field(default_factory=list)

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
                elif e.kind == "lead_brake":  # and so may a leader (_stage_lead)
                    late = front >= e.span.s1 - 10.0 - LEAD_GAP - LEAD_SPAWN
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


def _lane_clear(env, key: LaneKey, lo: float, hi: float) -> bool:
    """Whether no vehicle's centre lies on lane ``key`` between ``lo`` and ``hi`` [m]."""
    return not any(v.lane == key and lo <= v.s <= hi for v in env.traffic.vehicles)


def _on_route(ev: Events, env) -> list[tuple[TrafficVehicle, float]]:
    """Vehicles on a lane of the route, each with the route arc where its lane starts [m]."""
    starts = {sp.key: sp.s0 for sp in ev.spans}
    return [(v, starts[v.lane]) for v in env.traffic.vehicles if v.lane in starts]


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
    key = e.span.key
    # the leader appears LEAD_SPAWN ahead of the ego (on the event's block, nobody between)
    spawn = front + LEAD_SPAWN - e.span.s0
    if spawn < 2.0 or spawn + LEAD_GAP > e.span.s1 - e.span.s0 - 10.0:
        return False
    between = [
        (s0 + u.s, u) for u, s0 in _on_route(ev, env) if front < s0 + u.s < e.span.s0 + spawn + 10.0
    ]
    if between:  # the car ahead becomes the leader that brakes
        arc, u = min(between, key=lambda p: p[0])
        sc = u.script  # traffic, or an event car that drives on as traffic (not a stalled one)
        free = sc is None or not (sc.stalled or sc.parked or sc.braking or sc.brake_at)
        if not free or u.lane != key or arc - front < LEAD_MIN_GAP:
            return False
        u.script = VehicleScript("lead_brake", brake_at=(key, u.s + LEAD_BRAKE_AHEAD),
                                 decel=e.draw["decel"])  # fmt: skip
        e.actor_id, e.s = u.actor_id, arc + LEAD_BRAKE_AHEAD
        e.end_s, e.phase = e.s + PASS_AFTER["lead_brake"], "go"
        return True
    if not _lane_clear(env, key, spawn - 10, spawn + LEAD_GAP + 15):
        return False
    e.s = e.span.s0 + spawn + LEAD_GAP
    e.end_s = e.s + PASS_AFTER["lead_brake"]
    s_lane = spawn + LEAD_GAP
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
    ahead = [sp_s0 + u.s - u.length / 2 for u, sp_s0 in _on_route(ev, env) if sp_s0 + u.s > front]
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
        car.speed = PULL_OUT_SPEED  # it rolls out at once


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
        if _lane_clear(env, c.lane, s_lane - 12, s_lane + 12):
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


def build_events(
    town: Town,
    route: Route,
    rng: np.random.Generator,
    spacing: float,
    kinds: tuple[str, ...],
    first_id: int,
) -> Events:
    """The episode's :class:`Events`, actors included (ids from ``first_id`` on)."""
    out = Events(plan_events(town, route, rng, spacing, kinds), spans=route_spans(town, route))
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
