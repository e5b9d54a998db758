"""Passing a stalled car through the lane to the left (on a two-way street: the opposite lane).

When a ``blocked_lane`` event's car (:mod:`nmr_env.events`) stands in the route ahead and is
seen, the expert waits :data:`WAIT_GAP` behind it until the lane to its left is clear, then
drives a lateral offset of one lane width (left positive) along the route: a ramp of
:data:`RAMP` metres out, held past the car by :data:`CLEAR_AFTER`, and a ramp back, at most
:data:`PASS_SPEED`. Clear means no vehicle in that lane from :data:`CLEAR_BEHIND` behind the
ego to the end of the pass, nor an oncoming one that would reach it before the ego is back in
its lane (at :data:`ONCOMING_SPEED`, with :data:`CLEAR_TIME` to spare). Route arcs [m].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from expert.hazards import Hazard
from nmr_env.snapshot import ActorSnapshot, WorldSnapshot
from nmr_env.town import LANE_WIDTH

RAMP = 12.0  # [m] of route to move a lane across, each way
CLEAR_BEFORE = 2.0  # [m] the offset is full this far behind the car's rear
CLEAR_AFTER = 5.0  # [m] and held this far past its front
WAIT_GAP = 9.0  # [m] extra gap behind the car while waiting (room for the ramp)
PASS_SPEED = 6.0  # [m/s]
SEE_AHEAD = 45.0  # [m] a stalled car this far ahead of the front is planned for
CLEAR_BEHIND = 15.0  # [m]
ONCOMING_SPEED = 12.5  # [m/s] the fastest an oncoming car is assumed to come
CLEAR_TIME = 2.0  # [s]


@dataclass(frozen=True)
class Pass:
    """A planned pass: route arcs of the ramps [m] and the offset [m] (left positive)."""

    actor_id: int
    out0: float
    out1: float
    back0: float
    back1: float
    width: float = LANE_WIDTH

    def offset(self, s: np.ndarray) -> np.ndarray:
        """Lateral offset [m] at route arcs ``s``."""
        up = np.clip((s - self.out0) / (self.out1 - self.out0), 0.0, 1.0)
        down = np.clip((self.back1 - s) / (self.back1 - self.back0), 0.0, 1.0)
        f = np.minimum(up, down)
        return self.width * f * f * (3 - 2 * f)  # smoothstep


class Overtake:
    """The expert's pass of a stalled car (one at a time)."""

    def __init__(self) -> None:
        self.plan: Pass | None = None
        self.waiting: Hazard | None = None

    def reset(self) -> None:
        """Start a new route."""
        self.plan, self.waiting = None, None

    def update(self, snap: WorldSnapshot, actors: tuple[ActorSnapshot, ...]) -> None:
        """Plan, keep or end the pass; sets :attr:`waiting` while the lane is not clear."""
        front = snap.route_progress + snap.ego.size[0] / 2
        self.waiting = None
        if self.plan is not None and front - snap.ego.size[0] > self.plan.back1:
            self.plan = None
        if self.plan is not None:
            return
        by_id = {a.actor_id: a for a in actors}
        for e in snap.events:
            car = by_id.get(e.actor_id)
            if e.kind != "blocked_lane" or car is None or not 0 < e.s - front < SEE_AHEAD:
                continue
            rear, ahead = e.s - car.size[0] / 2, e.s + car.size[0] / 2
            out1 = rear - CLEAR_BEFORE
            out0 = max(out1 - RAMP, front - 2.0)
            plan = Pass(car.actor_id, out0, out1, ahead + CLEAR_AFTER, ahead + CLEAR_AFTER + RAMP)
            if rear - front < WAIT_GAP + 4.0 and self._clear(snap, actors, plan, front):
                self.plan = plan
            else:
                self.waiting = Hazard(max(rear - front - WAIT_GAP, 0.0), 0.0, "vehicle")
            return

    @staticmethod
    def _clear(snap: WorldSnapshot, actors, plan: Pass, front: float) -> bool:
        route = snap.route
        d = np.diff(route.points, axis=0)
        t = len(route.points) - 1
        pass_time = (plan.back1 - front) / PASS_SPEED
        for a in actors:
            if a.kind == "static" or a.actor_id == plan.actor_id:
                continue
            xy = np.asarray(a.position[:2])
            i = int(np.argmin(np.linalg.norm(route.points - xy, axis=1)))
            j = min(i, t - 1)
            u = d[j] / max(np.linalg.norm(d[j]), 1e-9)
            rel = xy - route.points[i]
            lateral = u[0] * rel[1] - u[1] * rel[0]
            s = float(route.s[i])
            if abs(lateral - plan.width) > plan.width / 2 + 1.2:
                continue
            if (
                not front - CLEAR_BEHIND
                <= s
                <= plan.back1 + ONCOMING_SPEED * (pass_time + CLEAR_TIME)
            ):
                continue
            oncoming = float(np.dot(a.velocity[:2], u)) < -0.5
            if s <= plan.back1 + 5.0 or oncoming:
                return False
        return True
