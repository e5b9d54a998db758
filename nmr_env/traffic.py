"""Background traffic: IDM car-following and MOBIL lane changes in lane coordinates.

Each vehicle lives on a highway-env lane as ``(lane, s, r)``: ``s`` [m] along the lane, ``r`` [m]
a lateral offset that decays to zero after a lane change. Every step a vehicle looks ahead along
its lane and its planned next lanes for the nearest obstacle: another vehicle, the ego, the stop
line of a red or yellow light, or a pedestrian in its path. The ego counts both as an occupant
of the lane it is located on and by its body wherever it lies across a vehicle's path (off its
lane, inside a junction, drifting over a lane line), as a driver brakes for a car in the way.
The IDM (:mod:`nmr_env.idm`) turns the gap to it into an acceleration. MOBIL (Kesting et al.,
2007) decides lane changes between parallel lanes of a road. Vehicles are drawn on the terrain
by the caller (``surface_frames``); their motion along the lane is the IDM's, independent of the
grade.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nmr_env.idm import IDMParams, idm_acceleration
from nmr_env.pedestrians import EgoBody
from nmr_env.town import LANE_WIDTH, LaneKey, Town

#: The traffic's car following (bumper-to-bumper gaps); it brakes at most at its physical limit.
TRAFFIC_IDM = IDMParams(accel=2.0, decel=3.0, headway=1.4, gap=2.5, delta=4.0, max_decel=8.0)
LOOKAHEAD = 60.0  # how far ahead obstacles are searched [m]
# MOBIL parameters.
POLITENESS = 0.3
LANE_CHANGE_THRESHOLD = 0.3  # [m/s²]
SAFE_DECEL = 4.0  # largest deceleration imposed on the new follower [m/s²]
LANE_CHANGE_TAU = 1.0  # time constant of the lateral offset decay [s]
MOBIL_PERIOD = 1.0  # seconds between lane-change decisions of a vehicle
# Pedestrians count as in a vehicle's path inside this corridor ahead of it [m].
PED_CORRIDOR_HALF_WIDTH = 2.2
STOP_LINE_MARGIN = 1.0  # vehicles stop with their bumper this far before the line [m]
# The ego's body blocks a vehicle's path where it comes this close to its lane's centreline,
# beyond the two half widths [m], within this reach of its centre [m].
EGO_CLEARANCE = 0.3
EGO_REACH = 30.0
PULL_OUT_SLOPE = math.tan(math.radians(25.0))  # a merging event car's sideways speed / speed
FREEZE_AFTER_CRASH = 5.0  # a vehicle hit by the ego stands still this long [s]


@dataclass
class TrafficVehicle:
    """One background vehicle.

    Attributes:
        actor_id: unique id among the episode's actors.
        lane: current lane key.
        s: longitudinal position of its centre on the lane [m].
        speed: speed along the lane [m/s].
        desired_speed: IDM free-road speed v0 [m/s].
        plan: the next lanes it will take.
        lateral: lateral offset from the lane centre [m] (non-zero only during lane changes).
        size: ``(length, width, height)`` [m].
        colour: RGBA for rendering.
    """

    actor_id: int
    lane: LaneKey
    s: float
    speed: float
    desired_speed: float
    plan: list[LaneKey] = field(default_factory=list)
    lateral: float = 0.0
    size: tuple[float, float, float] = (4.5, 1.9, 1.5)
    colour: tuple[float, float, float, float] = (0.8, 0.1, 0.1, 1.0)
    frozen_until: float = -1.0
    next_decision: float = 0.0
    #: a scenario event's script (:class:`nmr_env.events.VehicleScript`); ``None``: traffic.
    script: Any = None

    @property
    def length(self) -> float:
        """Bumper-to-bumper length [m]."""
        return self.size[0]


@dataclass(frozen=True)
class LaneOccupant:
    """Something on a lane that others must follow: centre ``s`` [m], length [m], speed [m/s]."""

    s: float
    length: float
    speed: float
    actor_id: int


def traffic_acceleration(speed: float, desired: float, gap: float, leader_speed: float) -> float:
    """The traffic's IDM acceleration [m/s²] behind a leader.

    For a bumper ``gap`` [m] to a leader at ``leader_speed`` [m/s]:
    :func:`nmr_env.idm.idm_acceleration` with :data:`TRAFFIC_IDM`.
    """
    return idm_acceleration(TRAFFIC_IDM, speed, desired, gap, leader_speed)


class Traffic:
    """All background vehicles of an episode.

    Args:
        town: the town they drive in.
        rng: randomness for spawning and route choices.
        density: vehicles per kilometre of lane [1/km].
        keep_clear: ``(xy, radius)`` region [m] where no vehicle spawns (the ego's start).
        first_id: actor id of the first vehicle.
    """

    def __init__(
        self,
        town: Town,
        rng: np.random.Generator,
        density: float,
        keep_clear: tuple[np.ndarray, float],
        first_id: int,
    ) -> None:
        self.town = town
        self.rng = rng
        self.vehicles: list[TrafficVehicle] = []
        self._siblings: dict[LaneKey, list[LaneKey]] = {}
        for nxt in town.successors.values():
            if len(nxt) > 1:
                for k in nxt:
                    self._siblings[k] = nxt
        lanes = town.edge_lanes
        lengths = np.array([town.lane(k).length for k in lanes])
        count = int(round(density * lengths.sum() / 1000.0))
        palette = [
            (0.75, 0.1, 0.1),
            (0.1, 0.25, 0.7),
            (0.85, 0.85, 0.85),
            (0.15, 0.15, 0.15),
            (0.9, 0.7, 0.1),
            (0.2, 0.55, 0.25),
            (0.55, 0.55, 0.6),
        ]
        for _ in range(count * 10):
            if len(self.vehicles) >= count:
                break
            key = lanes[rng.choice(len(lanes), p=lengths / lengths.sum())]
            lane = town.lane(key)
            if lane.length < 25:
                continue
            s = float(rng.uniform(6.0, lane.length - 12.0))
            xy = lane.position(s, 0.0)
            if np.linalg.norm(xy - keep_clear[0]) < keep_clear[1]:
                continue
            if any(v.lane == key and abs(v.s - s) < 14.0 for v in self.vehicles):
                continue
            desired = float(rng.uniform(8.0, 12.5))
            colour = palette[rng.integers(len(palette))]
            length = float(rng.uniform(4.2, 5.0))
            v = TrafficVehicle(
                actor_id=first_id + len(self.vehicles),
                lane=key,
                s=s,
                speed=0.7 * desired,
                desired_speed=desired,
                size=(length, 1.9, float(rng.uniform(1.4, 1.8))),
                colour=(*colour, 1.0),
                next_decision=float(rng.uniform(0, MOBIL_PERIOD)),
            )
            self._extend_plan(v)
            self.vehicles.append(v)

    def _extend_plan(self, v: TrafficVehicle, depth: int = 3) -> None:
        last = v.plan[-1] if v.plan else v.lane
        while len(v.plan) < depth:
            options = self.town.successors.get(last, [])
            if not options:
                break
            last = options[self.rng.integers(len(options))]
            v.plan.append(last)

    def _occupancy(self, ego: LaneOccupant | None, ego_lane: LaneKey | None) -> dict:
        occ: dict[LaneKey, list[LaneOccupant]] = {}
        for v in self.vehicles:
            if v.script is not None and v.script.parked:
                continue  # parked beside the lane until it pulls out
            occ.setdefault(v.lane, []).append(LaneOccupant(v.s, v.length, v.speed, v.actor_id))
        if ego is not None and ego_lane is not None:
            occ.setdefault(ego_lane, []).append(ego)
        return occ

    def _leader_gap(
        self,
        v: TrafficVehicle,
        lanes: list[LaneKey],
        s: float,
        occ: dict,
        light_state: np.ndarray,
        ignore_ego: bool = False,
    ) -> tuple[float, float]:
        """Bumper gap [m] and speed [m/s] of the nearest obstacle along ``lanes`` from ``s``.

        ``ignore_ego``: the ego (actor id -1) is no obstacle (an event car that does not yield).
        """
        base = -s  # distance from v's centre to the start of the current lane in the scan
        best_gap, best_speed = np.inf, 0.0
        for i, key in enumerate(lanes):
            lane = self.town.lane(key)
            candidates = list(occ.get(key, []))
            if i > 0:
                for sib in self._siblings.get(key, []):
                    if sib != key:
                        candidates += [o for o in occ.get(sib, []) if o.s < 10.0]
            for o in candidates:
                if o.actor_id == v.actor_id or (i == 0 and o.s <= s):
                    continue
                if ignore_ego and o.actor_id == -1:
                    continue
                gap = base + o.s - (v.length + o.length) / 2
                if gap < best_gap:
                    best_gap, best_speed = gap, o.speed
            aid = self.town.approach_of_lane.get(key)
            if aid is not None and (i > 0 or s < lane.length):
                state = light_state[aid]
                gap = base + lane.length - v.length / 2 - STOP_LINE_MARGIN
                # On yellow, go if stopping comfortably is impossible (dilemma zone).
                must_stop = state == 2 or (
                    state == 1 and gap > v.speed**2 / (2 * TRAFFIC_IDM.decel)
                )
                if must_stop and gap > -1.0 and gap < best_gap:
                    best_gap, best_speed = max(gap, 0.0), 0.0
            base += lane.length
            if base > LOOKAHEAD or best_gap < base:
                break
        return best_gap, best_speed

    def _body_gap(self, v: TrafficVehicle, body: EgoBody) -> float:
        """Bumper gap [m] from ``v`` to the ego's ``body`` along ``v``'s path (inf: not on it).

        The body is its rear, centre and front points on its axis; one blocks the path where it
        lies within both half widths plus :data:`EGO_CLEARANCE` of the centreline of ``v``'s
        lane or planned lanes, ahead of ``v``'s centre. The gap is taken to that point less the
        body's half width (a body across the path reaches that far towards ``v``).
        """
        axis = np.array([np.cos(body.yaw), np.sin(body.yaw)])
        pts = body.centre + np.array([-0.5, 0.0, 0.5])[:, None] * body.length * axis
        half = (v.size[1] + body.width) / 2 + EGO_CLEARANCE
        base, best = -v.s, np.inf
        for key in [v.lane, *v.plan]:
            lane = self.town.lane(key)
            s, r = lane.project(pts)
            on = (np.abs(r) < half) & (s >= 0.0) & (s <= lane.length) & (base + s > 0.0)
            if on.any():
                best = min(best, float((base + s[on]).min()) - v.length / 2 - body.width / 2)
            base += lane.length
            if base > EGO_REACH or best < base:
                break
        return best

    def _pedestrian_gap(self, xy: np.ndarray, yaw: float, length: float, peds: np.ndarray) -> float:
        if len(peds) == 0:
            return np.inf
        rel = peds - xy
        fwd = rel @ np.array([np.cos(yaw), np.sin(yaw)])
        lat = rel @ np.array([-np.sin(yaw), np.cos(yaw)])
        ahead = (fwd > 0) & (fwd < 30.0) & (np.abs(lat) < PED_CORRIDOR_HALF_WIDTH)
        if not ahead.any():
            return np.inf
        return float(fwd[ahead].min() - length / 2 - 1.5)

    def step(
        self,
        dt: float,
        time: float,
        light_state: np.ndarray,
        pedestrians_xy: np.ndarray,
        ego: LaneOccupant | None = None,
        ego_lane: LaneKey | None = None,
        ego_body: EgoBody | None = None,
    ) -> None:
        """Advance every vehicle by ``dt`` [s] at simulation ``time`` [s].

        ``ego`` on ``ego_lane`` is the ego as a lane occupant; ``ego_body`` its footprint, which
        blocks any vehicle whose path it lies across (:meth:`_body_gap`).
        """
        occ = self._occupancy(ego, ego_lane)
        accels = []
        for v in self.vehicles:
            if time < v.frozen_until:
                accels.append(None)
                continue
            xy, yaw = self.pose_of(v)
            sc = v.script
            lights = np.zeros_like(light_state) if sc and sc.ignores_lights else light_state
            ignore_ego = bool(sc and sc.ignores_ego)
            gap, lead_speed = self._leader_gap(v, [v.lane, *v.plan], v.s, occ, lights, ignore_ego)
            merging = sc is not None and sc.kind == "cut_in" and abs(v.lateral) > 1.0
            ped_gap = np.inf if merging else self._pedestrian_gap(xy, yaw, v.length, pedestrians_xy)
            if ped_gap < gap:
                gap, lead_speed = ped_gap, 0.0
            near = ego_body is not None and np.hypot(*(ego_body.centre - xy)) < EGO_REACH
            if near and not ignore_ego:
                body_gap = self._body_gap(v, ego_body)
                if body_gap < gap:
                    gap, lead_speed = body_gap, 0.0
            acc = traffic_acceleration(v.speed, v.desired_speed, gap, lead_speed)
            accels.append(acc if sc is None else sc.acceleration(v, time, acc))
            if sc is None and time >= v.next_decision:
                v.next_decision = time + MOBIL_PERIOD
                self._mobil(v, occ, light_state, accels[-1])
        for v, acc in zip(self.vehicles, accels, strict=True):
            if acc is None:
                v.speed = 0.0  # frozen after a crash, or an event car standing
                continue
            v.speed = max(0.0, v.speed + acc * dt)
            v.s += v.speed * dt
            if v.script is not None and v.script.kind == "cut_in":
                # pulling out: no faster sideways than its heading allows
                move = min(abs(v.lateral) * (1 - np.exp(-dt / LANE_CHANGE_TAU)),
                           v.speed * dt * PULL_OUT_SLOPE)  # fmt: skip
                v.script.lateral_rate = -math.copysign(move / dt, v.lateral)
                v.lateral -= math.copysign(move, v.lateral)
            else:
                v.lateral *= np.exp(-dt / LANE_CHANGE_TAU)
            length = self.town.lane(v.lane).length
            while v.s > length and v.plan:
                v.s -= length
                v.lane = v.plan.pop(0)
                self._extend_plan(v)
                length = self.town.lane(v.lane).length

    def _mobil(self, v: TrafficVehicle, occ: dict, light_state: np.ndarray, acc_now: float) -> None:
        """Change to a parallel lane when MOBIL's incentive and safety criteria hold."""
        if v.lane not in self.town.road_of_lane or abs(v.lateral) > 0.3:
            return
        lane = self.town.lane(v.lane)
        if lane.length - v.s < 25.0 or v.s < 5.0:
            return
        fr, to, k = v.lane
        for k_new in (k - 1, k + 1):
            if not 0 <= k_new < self.town.config.lanes_per_direction:
                continue
            key_new = (fr, to, k_new)
            s_new = v.s * self.town.lane(key_new).length / lane.length
            others = [o for o in occ.get(key_new, []) if o.actor_id != v.actor_id]
            behind = [o for o in others if o.s < s_new]
            if any(abs(o.s - s_new) < (o.length + v.length) / 2 + 2.0 for o in others):
                continue
            acc_new, _ = self._leader_gap(v, [key_new], s_new, occ, light_state)
            a_self_new = traffic_acceleration(v.speed, v.desired_speed, acc_new, 0.0)
            follower_gain = 0.0
            if behind:
                f = max(behind, key=lambda o: o.s)
                gap_f = s_new - f.s - (v.length + f.length) / 2
                a_f_new = traffic_acceleration(f.speed, 10.0, gap_f, v.speed)
                if a_f_new < -SAFE_DECEL:
                    continue
                follower_gain = a_f_new - traffic_acceleration(f.speed, 10.0, np.inf, 0.0)
            if a_self_new - acc_now + POLITENESS * follower_gain > LANE_CHANGE_THRESHOLD:
                side = 1.0 if k_new < k else -1.0  # lane k_new < k lies to the right
                v.lateral = side * LANE_WIDTH
                v.lane, v.s, v.plan = key_new, s_new, []
                self._extend_plan(v)
                return

    def pose_of(self, v: TrafficVehicle) -> tuple[np.ndarray, float]:
        """Plan position ``(2,)`` [m] and heading [rad] of a vehicle."""
        x, y, yaw = self.town.lane(v.lane).pose_at(v.s)
        if v.lateral:
            x, y = x - v.lateral * math.sin(yaw), y + v.lateral * math.cos(yaw)
            rate = getattr(v.script, "lateral_rate", 0.0)
            if rate and v.speed > 0.1:  # a merging event car heads where it goes
                yaw += math.atan2(rate, v.speed)
        return np.array([x, y]), yaw

    def poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Plan positions ``(N, 2)`` [m], headings ``(N,)`` [rad] and speeds ``(N,)`` [m/s]."""
        if not self.vehicles:
            return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
        xy, yaw = zip(*(self.pose_of(v) for v in self.vehicles), strict=True)
        return np.stack(xy), np.array(yaw), np.array([v.speed for v in self.vehicles])

    def freeze(self, actor_id: int, until: float) -> None:
        """Stop the vehicle ``actor_id`` until ``until`` [s] (it was hit)."""
        for v in self.vehicles:
            if v.actor_id == actor_id:
                v.frozen_until, v.speed = until, 0.0
