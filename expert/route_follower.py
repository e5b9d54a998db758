"""A scripted privileged route follower: pure pursuit on the route, PI speed control.

This is the simple driver that exercises the environment until the full expert (lead-vehicle
following, pedestrian yielding, grade look-ahead) lands. It reads the privileged snapshot:
it steers by pure pursuit on the dense route polyline, tracks a cruise speed with a PI loop and a
grade feed-forward, and stops before a stop line whose light is yellow or red. It does not
yield to vehicles or pedestrians.
"""

from __future__ import annotations

import numpy as np

from nmr_env.dynamics import GRAVITY, VehicleParams
from nmr_env.route import START_OFFSET
from nmr_env.snapshot import WorldSnapshot

CRUISE_SPEED = 8.0  # [m/s]
LOOKAHEAD_TIME = 0.9  # pure-pursuit look-ahead [s]
MIN_LOOKAHEAD = 4.0  # [m]
TAU_SPEED = 1.2  # speed-error time constant [s]
KP_SPEED = 1.0 / TAU_SPEED  # [1/s]
KI_SPEED = 0.2  # [1/s²]
STOP_DECEL = 2.5  # comfortable deceleration for stop lines [m/s²]
STOP_MARGIN = 2.5  # stop with the front bumper this far before the line [m]


class RouteFollower:
    """Drives a :class:`~nmr_env.snapshot.WorldSnapshot` along its route.

    Args:
        params: the ego's physical parameters (for the feed-forward and the steering geometry).
        dt: control period [s].
    """

    def __init__(self, params: VehicleParams | None = None, dt: float = 0.1) -> None:
        self.params = params or VehicleParams()
        self.dt = dt
        self._integral = 0.0

    def reset(self) -> None:
        """Forget the integrator (new route)."""
        self._integral = 0.0

    def act(self, snap: WorldSnapshot) -> np.ndarray:
        """``(steer, throttle, brake)`` for the state ``snap``."""
        ego = snap.ego
        route = snap.route
        ahead = max(MIN_LOOKAHEAD, LOOKAHEAD_TIME * abs(ego.speed))
        s_aim = min(snap.route_progress + ahead, route.length)
        aim = np.array([np.interp(s_aim, route.s, route.points[:, k]) for k in (0, 1)])
        rel = aim - ego.position[:2]
        c, s = np.cos(ego.yaw), np.sin(ego.yaw)
        x, y = c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]
        curvature = 2 * y / max(x * x + y * y, 1e-6)
        steer = np.arctan(curvature * self.params.wheelbase) / self.params.max_steer

        target = CRUISE_SPEED
        stop = self._distance_to_red_stop_line(snap)
        required = 0.0  # deceleration needed to stop before the line [m/s²]
        if stop is not None:
            gap = stop - STOP_MARGIN
            target = min(target, np.sqrt(max(0.0, 2 * STOP_DECEL * gap)))
            required = ego.speed**2 / (2 * max(gap, 0.1)) if gap > -1.0 else 0.0
        err = target - ego.speed
        self._integral = float(np.clip(self._integral + err * self.dt, -5.0, 5.0))
        accel = KP_SPEED * err + KI_SPEED * self._integral + GRAVITY * np.sin(ego.pitch)
        if required > 0.5 * STOP_DECEL:
            accel = min(accel, -required + GRAVITY * np.sin(ego.pitch))
        engine_acc = self.params.max_engine_force / self.params.mass
        throttle = float(np.clip(accel / engine_acc, 0.0, 1.0))
        brake = float(np.clip(-accel / self.params.max_brake_decel, 0.0, 1.0))
        if target < 0.3 and ego.speed < 0.5:
            throttle, brake, self._integral = 0.0, 1.0, 0.0
        return np.array([np.clip(steer, -1, 1), throttle, brake], np.float32)

    @staticmethod
    def _distance_to_red_stop_line(snap: WorldSnapshot) -> float | None:
        """Route distance [m] from the ego's front to the next stop line on yellow or red."""
        ego_front = snap.route_progress + snap.ego.size[0] / 2
        town = snap.town
        s = -START_OFFSET  # the route starts START_OFFSET metres into its first lane
        for key in snap.route.lanes:
            s += town.lane(key).length
            aid = town.approach_of_lane.get(key)
            if aid is None or s < ego_front - 1.0:
                continue
            if s - ego_front > 60.0:
                return None
            if snap.lights[aid].state != "green":
                return s - ego_front
        return None
