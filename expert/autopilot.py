"""The privileged expert autopilot: route following, car following, lights, pedestrians, grades.

It reads the privileged :class:`~nmr_env.snapshot.WorldSnapshot`, never the pixels:

* **lateral**: pure pursuit on the dense route polyline (lane centres, junction connectors);
* **target speed**: a cruise speed under the town's limit, lowered ahead of curves so the lateral
  acceleration stays below :data:`expert.controllers.LATERAL_ACCEL`
  (:func:`expert.controllers.curve_speed_limit`), and ahead of blind crests so that it can stop
  within the sight distance (:mod:`expert.crest`);
* **hazards** (:mod:`expert.hazards`): the nearest of a lead vehicle, a pedestrian in or entering
  the path (seen through crests: the snapshot is privileged) and a stop line it must stop at
  becomes the leader of an Intelligent Driver Model, which gives the desired acceleration;
* **grade**: the speed loop feeds forward gravity on a pitch blended from the current pitch and
  the road's pitch :data:`GRADE_PREVIEW` seconds ahead, so it throttles before a climb and brakes
  before a descent, and neither stalls uphill nor overshoots a stop line downhill.
"""

from __future__ import annotations

import math

import numpy as np

from expert.controllers import (
    SpeedController,
    curve_speed_limit,
    lookahead_distance,
    pure_pursuit_steer,
)
from expert.crest import CrestSpeed
from expert.give_way import junction_hazards
from expert.hazards import Hazard, RouteWindow, actor_hazards, light_hazard
from expert.overtake import PASS_SPEED, Overtake
from expert.sight_gate import EventSight
from nmr_env.agent import Explanation
from nmr_env.dynamics import VehicleParams, pitch_on
from nmr_env.event_plan import route_spans
from nmr_env.idm import IDMParams, idm_acceleration
from nmr_env.snapshot import WorldSnapshot
from nmr_env.town import CRUISE_SPEED, SPEED_LIMIT

GRADE_PREVIEW = 0.6  # [s] of look-ahead for the grade feed-forward
#: The expert's car following (:mod:`nmr_env.idm`), behind any hazard it follows.
EXPERT_IDM = IDMParams(accel=2.0, decel=2.5, headway=1.2, gap=3.0)
STANDSTILL_GAP = {"vehicle": 3.0, "pedestrian": 4.0, "red_light": 1.5}  # IDM s0 per hazard [m]
MAX_DECEL = 7.5  # hardest braking the expert commands [m/s²]
BRAKE_ACCEL = -0.5  # [m/s²] a hazard-limited command below this is a decision to brake
#: [m/s] below this, a hazard holding the car back is a decision to stay stopped (a brake
#: cause); not the speed loop's hold (:data:`expert.controllers.HOLD_SPEED`).
STAY_STOPPED_SPEED = 0.5
#: [m/s²] by which a hazard must lower the command below the free road's to hold the car: at its
#: standstill gap the IDM leaves a small positive command (it creeps to the gap), so a sign
#: test would miss every car standing at its line or in a queue.
HOLD_MARGIN = 1.0


def idm_accel(speed: float, desired: float, hazard: Hazard | None) -> float:
    """The expert's IDM acceleration [m/s²] behind ``hazard`` (free road if ``None``).

    The hazard is a leader at its distance and speed, with its kind's standstill gap
    (:data:`STANDSTILL_GAP`).
    """
    if hazard is None:
        return idm_acceleration(EXPERT_IDM, speed, desired)
    return idm_acceleration(EXPERT_IDM, speed, desired, hazard.distance, hazard.speed,
                            STANDSTILL_GAP[hazard.kind])  # fmt: skip


class Autopilot:
    """Drives a :class:`~nmr_env.snapshot.WorldSnapshot` along its route.

    Args:
        params: the ego's physical parameters (the steering geometry and the model the speed
            loop inverts).
        dt: control period [s].
        cruise_speed: speed on a free, straight road [m/s].
    """

    privileged = True
    needs_images = False

    def __init__(
        self,
        params: VehicleParams | None = None,
        dt: float = 0.1,
        cruise_speed: float = CRUISE_SPEED,
    ) -> None:
        if not 0 < cruise_speed <= SPEED_LIMIT:
            raise ValueError(f"cruise_speed must be in (0, {SPEED_LIMIT}] m/s, got {cruise_speed}")
        self.params = params or VehicleParams()
        self.dt = dt
        self.cruise_speed = cruise_speed
        self.speed = SpeedController(self.params, dt)
        self.crest = CrestSpeed()
        self.sight = EventSight()
        self.overtake = Overtake()
        self.actor_speed: dict[int, float] = {}  # vehicles' speeds at the last control [m/s]
        self._spans: tuple = (None, [])  # (route, its lanes' arc ranges)
        self.last_hazard: Hazard | None = None
        self.brake_cause = ""

    def reset(self) -> None:
        """Start a new route."""
        self.speed.reset()
        self.sight.reset()
        self.overtake.reset()
        self.actor_speed = {}
        self.last_hazard = None
        self.brake_cause = ""

    def act(self, obs: dict | None, snapshot: WorldSnapshot | None) -> np.ndarray:
        """The agent interface (:class:`nmr_env.rollout.Agent`): drives from the snapshot."""
        if snapshot is None:
            raise ValueError("the expert is privileged: act() needs the world snapshot")
        return self.control(snapshot)

    def explain(self) -> Explanation:
        """The last :meth:`control`'s hazard and brake cause (the agent interface)."""
        h = self.last_hazard
        if h is None:
            return Explanation(agent="expert", stop_cause=self.brake_cause)
        kind = "red_light" if h.kind == "red_light" else "obstacle"
        return Explanation(
            agent="expert", hazard=kind, hazard_distance=float(h.distance),
            stop_cause=self.brake_cause, brake_cause=self.brake_cause or "none",
        )  # fmt: skip

    def control(self, snap: WorldSnapshot) -> np.ndarray:
        """``(steer, throttle, brake)`` for the state ``snap``.

        Sets :attr:`last_hazard` (the hazard that limits the acceleration, if any) and
        :attr:`brake_cause` (its kind when the expert decides to brake, a command below
        :data:`BRAKE_ACCEL`, or to stay stopped for it, below :data:`STAY_STOPPED_SPEED` with the
        hazard holding the command :data:`HOLD_MARGIN` under the free road's; else ``""``).
        """
        ego = snap.ego
        snap = self.sight.filter(snap)  # event actors only once a camera could see them
        self.overtake.update(snap, snap.actors)
        plan = self.overtake.plan
        offset = plan.offset if plan is not None else None
        steer = self._steer(snap, offset)
        window = RouteWindow(snap, offset)
        crest = self.crest.limit(snap.route, snap.terrain, snap.route_progress)
        target = min(self.cruise_speed, self._curve_speed(snap), crest)
        if plan is not None:
            target = min(target, PASS_SPEED)
        hazards = actor_hazards(snap, window)
        if snap.events:  # give way in junctions (events make the conflicts)
            permissive = {e.actor_id for e in snap.events if e.kind == "give_way"}
            if self._spans[0] is not snap.route:  # the route's lanes, once per route
                self._spans = (snap.route, route_spans(snap.town, snap.route))
            hazards += junction_hazards(
                snap, snap.actors, self._spans[1], permissive, self.actor_speed
            )
            self.actor_speed = {
                a.actor_id: float(np.hypot(*a.velocity[:2]))
                for a in snap.actors
                if a.kind == "vehicle"
            }
        if self.overtake.waiting is not None:
            hazards.append(self.overtake.waiting)
        light = light_hazard(snap, ego.speed)
        if light is not None:
            hazards.append(light)
        accel = self.speed.track(ego.speed, target)
        free = accel
        self.last_hazard = None
        for h in hazards:
            a = idm_accel(ego.speed, target, h)
            if a < accel:
                accel, self.last_hazard = a, h
        accel = max(accel, -MAX_DECEL)
        h = self.last_hazard
        held = ego.speed < STAY_STOPPED_SPEED and accel < free - HOLD_MARGIN
        self.brake_cause = h.kind if h is not None and (accel < BRAKE_ACCEL or held) else ""
        throttle, brake = self.speed.command(ego.speed, accel, self._preview_pitch(snap))
        return np.array([steer, throttle, brake], np.float32)

    def _steer(self, snap: WorldSnapshot, offset=None) -> float:
        ego, route = snap.ego, snap.route
        s_aim = min(snap.route_progress + lookahead_distance(ego.speed), route.length)
        aim = np.array([np.interp(s_aim, route.s, route.points[:, k]) for k in (0, 1)])
        if offset is not None:  # a pass: aim beside the route
            i = min(int(np.searchsorted(route.s, s_aim)), len(route.points) - 1)
            d = route.points[i] - route.points[max(i - 1, 0)]
            n = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-9)
            aim = aim + float(offset(np.array([s_aim]))[0]) * n
        rel = aim - ego.position[:2]
        c, s = math.cos(ego.yaw), math.sin(ego.yaw)
        return pure_pursuit_steer(self.params, c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1])

    def _curve_speed(self, snap: WorldSnapshot) -> float:
        """Highest speed [m/s] from which every curve of the next 40 m is taken comfortably."""
        route = snap.route
        lo = int(np.searchsorted(route.s, snap.route_progress))
        hi = int(np.searchsorted(route.s, snap.route_progress + 40.0))
        a = max(lo - 1, 0)
        pts = route.points[a : hi + 2]
        if len(pts) < 3:
            return self.cruise_speed
        return curve_speed_limit(pts, route.s[a : a + len(pts)] - snap.route_progress)

    def _preview_pitch(self, snap: WorldSnapshot) -> float:
        """Pitch [rad] for the feed-forward: now blended with the road ``GRADE_PREVIEW`` s ahead."""
        ego, route = snap.ego, snap.route
        s_ahead = min(snap.route_progress + max(ego.speed, 0.0) * GRADE_PREVIEW, route.length)
        x, y = (float(np.interp(s_ahead, route.s, route.points[:, k])) for k in (0, 1))
        i = min(int(np.searchsorted(route.s, s_ahead)), len(route.points) - 2)
        d = route.points[i + 1] - route.points[i]
        ahead = pitch_on(snap.terrain, x, y, math.atan2(d[1], d[0]))
        return 0.5 * (ego.pitch + ahead)
