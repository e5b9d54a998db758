"""Failure attribution: why each infraction happened and why a route ended unfinished.

While a benchmark route runs, a :class:`Tracer` keeps one :class:`StepRecord` per step: what the
agent believed (its flagged hazard, whether its controller was creeping or overriding a red) and
the truth at that state — the light governing the ego's lane, what the privileged expert would
brake for at that state (a shadow :class:`~expert.autopilot.Autopilot` on the same snapshot),
and the ego's signed lateral offset from its route. :func:`attribute` then classifies every
infraction and every blocked / timed-out / deviated route end into one of :data:`CAUSES`
from the records of the seconds before it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nmr_env.agent import Explanation
from nmr_env.lights import governing_light
from nmr_env.snapshot import WorldSnapshot

#: Every cause an event can be attributed to, with what it means.
CAUSES: dict[str, str] = {
    "red_not_seen": "ran a red light it never flagged in the seconds before",
    "red_seen_late": "flagged the red, but too late to stop before the line",
    "red_released": "flagged the stop, then dropped it before the line while it was yellow or red",
    "red_committed": "judged a yellow too close to stop for and went on (the dilemma zone)",
    "red_overridden": "stood at the red past the controller's patience and crept through it",
    "obstacle_missed": "the expert would have braked for it; the agent flagged nothing",
    "braked_too_late": "flagged an obstacle, but still hit it",
    "off_lane": "left its lane (waypoints or steering), hit what stood beside it",
    "struck_while_standing": "stood still and was hit",
    "unforeseen": "a collision neither the agent nor the expert saw coming",
    "stuck_after_collision": "stood for good where a collision left it",
    "false_stop_red": "stood at a green light or a free road it read as red",
    "false_stop_obstacle": "stood for an obstacle that was not there",
    "waiting_on_hazard": "stood behind a true hazard that never cleared",
    "plan_stands_still": "stood with nothing flagged: its waypoints asked for no speed",
    "too_slow": "drove, but too slowly to finish in time",
    "off_route": "left its route",
}
WINDOW = 3.0  # [s] of records before an event that explain it
LANE_OFF = 1.2  # [m] of lateral offset from the route that counts as off the lane
STANDING = 0.1  # [m/s]
STRUCK_SPEED = 0.3  # [m/s] at most this fast when hit: struck while standing
RELEASE_STEPS = 3  # records without the red belief before a crossing that make it a release
CROSSING_NEAR = 5.0  # [m] a record this close to a stop line is about the line being crossed
LIGHT_HORIZON = 60.0  # [m] ahead within which a record names the light governing the lane
STOP_LIGHTS = ("yellow", "red")  # light states whose stop line is an infraction to cross


@dataclass(frozen=True)
class StepRecord:
    """One step's belief and truth.

    Attributes:
        time: simulation time [s].
        speed: the ego's speed [m/s].
        lateral: signed offset of the ego from its route, left positive [m].
        belief: the agent's flagged hazard (``"red_light"``, ``"obstacle"`` or ``""``).
        creeping: its controller creeps (unsticks itself).
        red_override: the creep overrides a predicted red.
        target_speed: the speed its plan asked for [m/s] (NaN when unknown).
        light: state of the light governing the ego's lane within 60 m (``""``: none).
        light_distance: front bumper to that light's stop line [m] (inf: none).
        expert_brake: what the expert would brake for here (``"red_light"``, ``"pedestrian"``,
            ``"vehicle"`` or ``""``).
        committed: the agent had committed to pass a yellow it judged too close to stop for
            (:attr:`nmr_env.agent.Explanation.committed`).
    """

    time: float
    speed: float
    lateral: float
    belief: str
    creeping: bool
    red_override: bool
    target_speed: float
    light: str
    light_distance: float
    expert_brake: str
    committed: bool = False


class Tracer:
    """Collects the :class:`StepRecord` of every step of one route (an ``on_step`` helper)."""

    def __init__(self) -> None:
        from expert.autopilot import Autopilot

        self.shadow = Autopilot()
        self.records: list[StepRecord] = []

    def add(self, snap: WorldSnapshot, explanation: Explanation) -> None:
        """Record the state ``snap`` with the agent's ``explanation`` of its last action."""
        self.shadow.control(snap)
        light = governing_light(snap, LIGHT_HORIZON)
        e = explanation
        self.records.append(
            StepRecord(
                time=float(snap.time),
                speed=float(snap.ego.speed),
                lateral=route_offset(snap),
                belief=e.hazard,
                creeping=e.creeping,
                red_override=e.red_override,
                target_speed=float(e.control.target_speed),
                light=light.light.state if light else "",
                light_distance=float(light.distance) if light else float("inf"),
                expert_brake=self.shadow.brake_cause,
                committed=e.committed,
            )
        )


def _nearest_segment(snap: WorldSnapshot) -> tuple[np.ndarray, np.ndarray]:
    """``(start, direction)`` [m] of the route segment that starts at the ego's nearest point."""
    pts = snap.route.points
    i = int(np.argmin(np.linalg.norm(pts - snap.ego.position[:2], axis=1)))
    j = min(i, len(pts) - 2)
    return pts[j], pts[j + 1] - pts[j]


def route_offset(snap: WorldSnapshot) -> float:
    """Signed lateral offset [m] of the ego from the nearest segment of its route (left +)."""
    start, d = _nearest_segment(snap)
    rel = snap.ego.position[:2] - start
    return float((d[0] * rel[1] - d[1] * rel[0]) / max(np.linalg.norm(d), 1e-9))


def route_heading_error(snap: WorldSnapshot) -> float:
    """The ego's heading minus its route's at the nearest segment [rad], in [-π, π)."""
    _, d = _nearest_segment(snap)
    return (snap.ego.yaw - math.atan2(d[1], d[0]) + math.pi) % (2 * math.pi) - math.pi


def attribute(records: list[StepRecord], infractions: list[dict], end_reason: str) -> list[dict]:
    """One ``{"event", "time", "cause"}`` per infraction and per unfinished route end.

    A red-light event also has ``light``: the state (``yellow`` or ``red``) the line was
    crossed on, as the records last saw it within :data:`CROSSING_NEAR` of the line.
    """
    times = np.array([r.time for r in records])
    out = []
    for inf in infractions:
        near = (times <= inf["time"] + 1e-6) & (times >= inf["time"] - WINDOW)
        before = [records[k] for k in np.flatnonzero(near)]
        event = {"event": inf["kind"], "time": float(inf["time"]),
                 "cause": _infraction_cause(inf["kind"], before)}  # fmt: skip
        if inf["kind"] == "red_light":
            event["light"] = _crossed_on(before)
        out.append(event)
    if end_reason in ("blocked", "timeout", "route_deviation"):
        last = records[-1].time if records else 0.0
        cause = _end_cause(records, infractions, end_reason)
        out.append({"event": end_reason, "time": float(last), "cause": cause})
    return out


def _crossed_on(before: list[StepRecord]) -> str:
    """The state of the light whose line was crossed: the last record near a stop line."""
    near = [r.light for r in before if r.light_distance <= CROSSING_NEAR]
    return near[-1] if near else ""


def _infraction_cause(kind: str, before: list[StepRecord]) -> str:
    if not before:
        return "unforeseen"
    if kind == "red_light":
        if any(r.red_override for r in before):
            return "red_overridden"
        if any(r.committed for r in before):
            return "red_committed"
        flagged = [k for k, r in enumerate(before) if r.belief == "red_light"]
        if not flagged:
            return "red_not_seen"
        after = before[flagged[-1] + 1 :]
        if len(after) >= RELEASE_STEPS and after[0].light in STOP_LIGHTS:
            return "red_released"
        return "red_seen_late"
    # the ego's speed going into the contact: the step before it (the contact's own step ends
    # after the collision's impulse, which can stop a car that was driving)
    at = before[-2] if len(before) > 1 else before[-1]
    if kind == "collision_static":
        return "off_lane" if max(abs(r.lateral) for r in before) > LANE_OFF else "unforeseen"
    if abs(at.speed) <= STRUCK_SPEED:
        return "struck_while_standing"
    actor = "pedestrian" if kind == "collision_pedestrian" else "vehicle"
    if any(r.belief == "obstacle" for r in before):
        return "braked_too_late"
    if any(r.expert_brake == actor for r in before):
        return "obstacle_missed"
    if max(abs(r.lateral) for r in before) > LANE_OFF:
        return "off_lane"
    return "unforeseen"


def _end_cause(records: list[StepRecord], infractions: list[dict], end_reason: str) -> str:
    """Why a route ended unfinished, from the final spell of standing (if any)."""
    if end_reason == "route_deviation":
        return "off_route"
    k = len(records)
    while k > 0 and abs(records[k - 1].speed) < STANDING:
        k -= 1
    spell = records[k:]
    if len(spell) < 10:  # it was still moving at the end: a timeout while driving
        return "too_slow"
    start = spell[0].time
    if any(start - WINDOW <= i["time"] <= start + 1.0 for i in infractions
           if i["kind"].startswith("collision")):  # fmt: skip
        return "stuck_after_collision"
    red = sum(r.belief == "red_light" for r in spell)
    obstacle = sum(r.belief == "obstacle" for r in spell)
    truth = sum(bool(r.expert_brake) for r in spell)
    if truth > len(spell) / 2:
        return "waiting_on_hazard"
    if red >= obstacle and red > len(spell) / 4:
        return "false_stop_red"
    if obstacle > len(spell) / 4:
        return "false_stop_obstacle"
    return "plan_stands_still"


def cause_counts(routes: list[dict]) -> dict[str, int]:
    """How many events of ``routes`` (bench entries with ``attribution``) have each cause."""
    counts = dict.fromkeys(CAUSES, 0)
    for r in routes:
        for e in r.get("attribution", []):
            counts[e["cause"]] += 1
    return counts
