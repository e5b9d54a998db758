"""What stands in the expert's way: actors and red lights along the route ahead.

Every hazard is reduced to a point on the route polyline ahead of the ego's front bumper, with
its speed along the route, so one car-following law (IDM) handles a lead vehicle, a pedestrian
on or entering the path and a stop line whose light will not let the ego through. Positions are
plan (x, y) in the world frame [m]; route distances are arc lengths along the dense route [m].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmr_env.lights import governing_light
from nmr_env.snapshot import ActorSnapshot, WorldSnapshot
from nmr_env.timing import time_to_cover

HORIZON = 70.0  # route distance ahead that is searched [m]
PREDICTION_TIMES = tuple(0.5 * k for k in range(11))  # constant-velocity look-ahead [s]
VEHICLE_PREDICTION = 1.0  # [s] of look-ahead for vehicles crossing the route
MERGE_ANGLE = np.radians(4.0)  # a moving vehicle this far off the route heading may merge
MERGE_PREDICTION = 2.0  # [s] of look-ahead for a merging vehicle
ARRIVAL_SLACK = 10.0  # a predicted entry counts if the ego can be there this much sooner [m]
VEHICLE_MARGIN = 0.4  # lateral clearance kept from vehicles [m]
PEDESTRIAN_MARGIN = 1.0  # lateral clearance kept from pedestrians [m]
CROSSING_ANGLE = np.radians(30.0)  # a vehicle this far off the route heading is crossing it
PASS_MARGIN = 1.0  # pass ahead of an actor entering the path only with this much time [s]
COMMIT_MARGIN = 0.5  # pass a changing light only with this much time to spare [s]
COMFORT_STOP = 3.5  # deceleration the expert accepts to stop for a changing light [m/s²]


@dataclass(frozen=True)
class Hazard:
    """Something to stop behind.

    Attributes:
        distance: free route distance from the ego's front bumper to the hazard's near edge [m].
        speed: the hazard's speed along the route [m/s] (0 for a stop line).
        kind: ``"vehicle" | "pedestrian" | "red_light"``.
        actor_id: the actor's :attr:`~nmr_env.snapshot.ActorSnapshot.actor_id` (``None`` for a
            stop line).
    """

    distance: float
    speed: float
    kind: str
    actor_id: int | None = None


class RouteWindow:
    """The part of the route ahead of the ego, for projecting points onto it.

    ``offset`` maps route arcs [m] to a lateral shift [m] (left positive) of the path the ego
    drives (a pass, :mod:`expert.overtake`); ``None``: the route itself.
    """

    def __init__(self, snap: WorldSnapshot, offset=None) -> None:
        r = snap.route
        self.front = snap.route_progress + snap.ego.size[0] / 2
        self.ego_length = snap.ego.size[0]
        lo = int(np.searchsorted(r.s, snap.route_progress - snap.ego.size[0]))
        hi = int(np.searchsorted(r.s, self.front + HORIZON)) + 1
        self.points = r.points[lo:hi]
        self.s = r.s[lo:hi]
        d = np.diff(self.points, axis=0)
        d = np.concatenate([d, d[-1:]]) if len(d) else np.array([[1.0, 0.0]])
        self.heading = np.arctan2(d[:, 1], d[:, 0])
        if offset is not None:
            shift = offset(self.s)
            left = np.stack([-np.sin(self.heading), np.cos(self.heading)], axis=1)
            self.points = self.points + shift[:, None] * left

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Route distance [m], lateral distance [m] and route heading [rad] nearest to ``xy``."""
        d = np.linalg.norm(xy[:, None, :] - self.points[None], axis=2)
        i = np.argmin(d, axis=1)
        return self.s[i], d[np.arange(len(xy)), i], self.heading[i]


def actor_hazards(snap: WorldSnapshot, window: RouteWindow) -> list[Hazard]:
    """Vehicles and pedestrians in the ego's corridor now or within the prediction times."""
    ego_half_w = snap.ego.size[1] / 2
    ego_xy = snap.ego.position[:2]
    lo, hi = window.points.min(axis=0), window.points.max(axis=0)  # the corridor's box [m]
    t_max = PREDICTION_TIMES[-1]
    out = []
    for a in snap.actors:
        if a.kind == "static":
            continue
        p = a.position[:2]
        if np.linalg.norm(p - ego_xy) > HORIZON + 10.0:
            continue
        # Far from the corridor's box along its whole predicted path: never inside (the lateral
        # test of _actor_hazard is against the same points, with at most this reach).
        reach = ego_half_w + (a.size[0] + a.size[1]) / 2 + PEDESTRIAN_MARGIN
        q = p + t_max * a.velocity[:2]
        if np.any(np.minimum(p, q) > hi + reach) or np.any(np.maximum(p, q) < lo - reach):
            continue
        hazard = _actor_hazard(a, window, ego_half_w, snap.ego.speed)
        if hazard is not None:
            out.append(hazard)
    return out


def _actor_hazard(
    a: ActorSnapshot, window: RouteWindow, ego_half_w: float, ego_speed: float
) -> Hazard | None:
    """The hazard ``a`` makes, predicted at constant velocity.

    A predicted entry into the corridor at time τ counts when the ego could reach that point by
    then (route gap ≤ speed·τ + :data:`ARRIVAL_SLACK`): a pedestrian that will have crossed
    before the ego arrives does not stop it; one it would meet in the path does.
    """
    pedestrian = a.kind == "pedestrian"
    times = np.array(PREDICTION_TIMES)
    if not pedestrian:
        _, _, head = window.project(a.position[None, :2])
        off = abs(np.angle(np.exp(1j * (a.yaw - head[0]))))
        moving = float(np.linalg.norm(a.velocity[:2])) > 0.5
        if CROSSING_ANGLE < off < np.pi - CROSSING_ANGLE:
            times = times[times <= VEHICLE_PREDICTION]  # crossing: near-term prediction only
        elif moving and MERGE_ANGLE < off < CROSSING_ANGLE:
            times = times[times <= MERGE_PREDICTION]  # merging into the lane: where it heads
        else:
            times = times[:1]  # along or against the lane: where it is now
    xy = a.position[None, :2] + times[:, None] * a.velocity[None, :2]
    s, lateral, head = window.project(xy)
    rel = a.yaw - head
    extent_across = np.abs(np.sin(rel)) * a.size[0] / 2 + np.abs(np.cos(rel)) * a.size[1] / 2
    extent_along = np.abs(np.cos(rel)) * a.size[0] / 2 + np.abs(np.sin(rel)) * a.size[1] / 2
    margin = PEDESTRIAN_MARGIN if pedestrian else VEHICLE_MARGIN
    inside = lateral <= ego_half_w + extent_across + margin
    ahead = s + extent_along > window.front - window.ego_length  # alongside counts too
    gap = s - extent_along - window.front
    reachable = gap <= max(ego_speed, 2.0) * times + ARRIVAL_SLACK
    hit = inside & ahead & (s < window.s[-1]) & (reachable | (times == 0))
    if not hit.any():
        return None
    k = int(np.argmax(hit))
    if times[k] > 0 and _passes_first(
        float(gap[k]), 2 * float(extent_along[k]) + window.ego_length, ego_speed, times[k]
    ):
        return None
    if k == 0:
        along = float(a.velocity[0] * np.cos(head[0]) + a.velocity[1] * np.sin(head[0]))
    else:
        along = 0.0  # entering the path: treat it as standing where it will be
    return Hazard(max(float(gap[k]), 0.0), max(along, 0.0), a.kind, a.actor_id)


def _passes_first(gap: float, length: float, speed: float, arrival: float) -> bool:
    """Whether the ego, holding ``speed`` [m/s], clears a point ``gap`` [m] ahead in time.

    The point must be cleared (``length``: ego plus actor extent [m]) before the actor arrives
    there at ``arrival`` [s], with :data:`PASS_MARGIN` to spare.
    """
    return (gap + length) / max(speed, 0.1) < arrival - PASS_MARGIN


def light_hazard(snap: WorldSnapshot, speed: float) -> Hazard | None:
    """The next stop line whose light the ego must stop for, if any.

    Yellow and red stop the ego. A green light stops it too when it will change before the ego's
    front reaches the line at its current speed and a comfortable stop is still possible; the
    expert never enters a junction on yellow.
    """
    ahead = governing_light(snap, HORIZON)
    if ahead is None:
        return None
    light, gap = ahead.light, ahead.distance
    if light.state != "green":
        return Hazard(gap, 0.0, "red_light")
    reach = time_to_cover(gap, speed)
    can_stop = speed * speed / (2 * COMFORT_STOP) < gap
    if reach > light.time_to_change - COMMIT_MARGIN and can_stop:
        return Hazard(gap, 0.0, "red_light")
    return None
