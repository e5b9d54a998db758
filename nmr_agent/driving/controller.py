"""The closed-loop controller shared by the NMR and planar agents (after TransFuser's PIDs).

From four waypoints (ego frame [m], 0.5 s apart) to ``(steer, throttle, brake)``:

* **lateral**: a PID on the heading error to the aim point (the mean of the first two
  waypoints), positive to the left; given a path (a model with a path head), the expert's own
  law instead: pure pursuit on the point of the path at the expert's look-ahead
  (:func:`path_aim`), which does not shrink onto the car when it slows as the waypoints do;
* **longitudinal**: the target speed is the speed the plan reaches, the mean spacing of its last
  :data:`SPEED_SEGMENTS` waypoint segments over 0.5 s (the mean over the whole plan lags behind an
  expert that accelerates from a stop), capped; a PID on
  the speed error gives the acceleration command, plus a grade feed-forward ``g·sin(θ)`` from the
  road ahead when the agent predicts a surface (NMR); brake when the target is (nearly) zero or
  when the ego is much faster than the target;
* **hazards**: a flagged hazard with its distance along the path becomes the standing leader of
  the expert's Intelligent Driver Model (:func:`expert.autopilot.idm_accel`), which caps the
  acceleration, so the car slows behind it and stops short of it instead of braking in full at
  first sight; a hazard without a distance brakes in full;
* **creep**: after :data:`CREEP_AFTER` seconds at standstill with nothing flagged ahead, drive at
  :data:`CREEP_SPEED` for :data:`CREEP_DURATION` seconds, so a timid model cannot stall forever
  (the ego rolls up until the model flags the stop zone, as a driver rolls up to the line);
  after :data:`RED_PATIENCE` seconds held by a predicted red light — longer than any red phase of
  the towns' light cycles — the red is taken for a false detection and a creep of
  :data:`RED_OVERRIDE` seconds overrides it (never a predicted obstacle). TransFuser++'s agent
  unsticks itself the same way.

Every controller takes ``dt`` explicitly; gains come from named constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from expert.autopilot import idm_accel
from expert.controllers import lookahead_distance, pure_pursuit_steer
from expert.hazards import Hazard
from nmr_env.dynamics import GRAVITY, VehicleParams
from nmr_env.labels import LABEL_DT, PATH_SPACING

MAX_SPEED = 9.0  # [m/s] cap on the target speed (the expert's cruise speed)
STOP_SPEED = 0.4  # target speeds below this mean stop [m/s]
OVERSPEED = 1.25  # brake when speed exceeds the target by this factor
STEER_KP, STEER_KI, STEER_KD = 1.0, 0.2, 0.1  # on the heading error [rad]
SPEED_KP, SPEED_KI, SPEED_KD = 0.5, 0.1, 0.0  # on the speed error [m/s] → accel/4 [1]
ACCEL_SCALE = 4.0  # [m/s²] acceleration of throttle = 1 (roughly, at low speed)
GRADE_GAIN = 1.0  # share of the predicted grade fed forward
INTEGRAL_WINDOW = 2.0  # [s] of error the PID integrators remember
SPEED_SEGMENTS = 2  # last waypoint segments whose spacing sets the target speed
CREEP_AFTER = 4.0  # [s] stuck with nothing ahead before creeping
CREEP_DURATION = 2.0  # [s]
CREEP_SPEED = 2.0  # [m/s]
RED_PATIENCE = 45.0  # [s] held by a predicted red before it is overridden (reds last ≤ 40.5 s)
RED_OVERRIDE = 5.0  # [s] the override lasts (long enough to clear the stop zone at creep speed)
ROUTE_GAIN = 1.0  # share of the route target's bearing miss added to the aim
ROUTE_MIN_X, ROUTE_MAX_X = 10.0, 40.0  # [m] ahead, where the next route target corrects the aim
ROUTE_MAX_MISS = 2.5  # [m] a larger miss is a turn the plan knows better
#: Leader kind of the car-following law for each flagged hazard (its standstill gap s0).
IDM_LEADER = {"red_light": "red_light", "obstacle": "vehicle"}
BRAKE_DEADBAND = 0.3  # [m/s²] decelerations below this coast instead of braking
STANDSTILL = 0.1  # [m/s] below this the car stands
HOLD_SPEED = 0.3  # [m/s] below this, a hazard that still asks to slow holds the full brake
VEHICLE = VehicleParams()  # the ego's (the env's default vehicle)
MAX_BRAKE_DECEL = VEHICLE.max_brake_decel  # [m/s²] at brake = 1


def path_aim(path: np.ndarray, speed: float) -> np.ndarray:
    """The aim point ``(x, y)`` [m, ego frame] on ``path`` ``(P, 2+)`` at ``speed`` [m/s].

    ``path[k]`` lies ``(k + 1) · PATH_SPACING`` along the route (the ``path`` label); the aim is
    the point the expert's look-ahead (:func:`expert.controllers.lookahead_distance`) along it,
    interpolated between path points (the last one beyond the path's end).
    """
    p = np.asarray(path, np.float64)[:, :2]
    s = PATH_SPACING * np.arange(1, len(p) + 1)
    d = min(lookahead_distance(speed), float(s[-1]))
    return np.array([np.interp(d, s, p[:, 0]), np.interp(d, s, p[:, 1])])


def route_correction(
    waypoints: np.ndarray, target_point: np.ndarray | None, max_miss: float = ROUTE_MAX_MISS
) -> float:
    """Heading correction [rad] that steers the plan back onto the route's next target.

    The route's sparse targets lie on the lane centres. Where the next target is ahead and
    nearly in line with the plan (between :data:`ROUTE_MIN_X` and :data:`ROUTE_MAX_X` ahead,
    within ``max_miss`` [m] of the plan, extended straight past its end), the plan's
    lateral miss ``e`` at the target's distance ``x`` turns the aim by
    ``ROUTE_GAIN · atan(e / x)``: a plan that only holds the car's heading (the clone's copy of
    its own motion) no longer lets it drift out of its lane. Turns, where the target lies off
    the plan, are left to the plan.
    """
    if target_point is None:
        return 0.0
    tx, ty = float(target_point[0]), float(target_point[1])
    if not ROUTE_MIN_X <= tx <= ROUTE_MAX_X:
        return 0.0
    path = np.vstack([np.zeros(2), np.asarray(waypoints, float)[:, :2]])
    if np.any(np.diff(path[:, 0]) <= 1e-3):  # a plan that stands or turns back: no straight line
        return 0.0
    end, prev = path[-1], path[-2]
    if tx <= end[0]:
        y = float(np.interp(tx, path[:, 0], path[:, 1]))
    else:  # beyond the plan: extended straight
        y = end[1] + (end[1] - prev[1]) / (end[0] - prev[0]) * (tx - end[0])
    miss = ty - y
    if abs(miss) > max_miss:
        return 0.0
    return ROUTE_GAIN * math.atan2(miss, tx)


class PID:
    """A PID with a leaky integrator of ``INTEGRAL_WINDOW`` seconds.

    Args:
        kp, ki, kd: gains.
        dt: control period [s].
    """

    def __init__(self, kp: float, ki: float, kd: float, dt: float) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.kp, self.ki, self.kd, self.dt = kp, ki, kd, dt
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and the derivative memory."""
        self.integral = 0.0
        self.previous: float | None = None

    def __call__(self, error: float) -> float:
        """The control for ``error``."""
        decay = math.exp(-self.dt / INTEGRAL_WINDOW)
        self.integral = decay * self.integral + error * self.dt
        deriv = 0.0 if self.previous is None else (error - self.previous) / self.dt
        self.previous = error
        return self.kp * error + self.ki * self.integral + self.kd * deriv


@dataclass
class Decision:
    """What the controller decided (for videos and logs)."""

    target_speed: float = 0.0
    aim_angle: float = 0.0
    hazard: str = ""
    creeping: bool = False


class WaypointController:
    """Waypoints + hazards → ``(steer, throttle, brake)``.

    Args:
        dt: control period [s].
        route_max_miss: the largest plan-to-target miss [m] the route correction steers back.
    """

    def __init__(self, dt: float, route_max_miss: float = ROUTE_MAX_MISS) -> None:
        self.dt = dt
        self.route_max_miss = route_max_miss  # [m] (:func:`route_correction`)
        self.lateral = PID(STEER_KP, STEER_KI, STEER_KD, dt)
        self.longitudinal = PID(SPEED_KP, SPEED_KI, SPEED_KD, dt)
        self.reset()

    def reset(self) -> None:
        """Start a new route."""
        self.lateral.reset()
        self.longitudinal.reset()
        self.stuck = 0.0
        self.red_wait = 0.0
        self.creep_left = 0.0
        self.creep_through_red = False
        self.decision = Decision()

    def control(
        self,
        waypoints: np.ndarray,
        speed: float,
        hazard: str = "",
        grade: float = 0.0,
        hazard_distance: float | None = None,
        target_point: np.ndarray | None = None,
        path: np.ndarray | None = None,
    ) -> np.ndarray:
        """``(steer, throttle, brake)`` for ``waypoints`` ``(H, 3)`` at ``speed`` [m/s].

        ``hazard`` (``"red_light"``, ``"obstacle"`` or empty) at ``hazard_distance`` [m] from the
        front bumper along the path is followed with the IDM (in full braking when no distance
        is given); ``grade`` [rad] is the predicted road pitch ahead relative to the body (0 for
        planar); ``target_point`` (ego frame [m]), the route's next target, corrects the aim
        where the plan misses it (:func:`route_correction`). Given ``path`` ``(P, 3)`` (ego frame
        [m], the route's lane centre ahead), the car steers by pure pursuit on it
        (:func:`path_aim`) instead, without the route correction.
        """
        wp = np.asarray(waypoints, np.float64)
        if path is not None:
            aim = path_aim(path, speed)
            angle = math.atan2(aim[1], max(aim[0], 1e-3))
            steer = pure_pursuit_steer(VEHICLE, float(aim[0]), float(aim[1]))
        else:
            aim = wp[:2, :2].mean(0)
            angle = math.atan2(aim[1], max(aim[0], 1e-3)) + route_correction(
                wp, target_point, self.route_max_miss
            )
            steer = float(np.clip(self.lateral(angle), -1.0, 1.0))
        spacing = np.linalg.norm(np.diff(np.vstack([np.zeros(2), wp[:, :2]]), axis=0), axis=1)
        target = float(min(np.mean(spacing[-SPEED_SEGMENTS:]) / LABEL_DT, MAX_SPEED))
        stopped = abs(speed) < STANDSTILL
        self.stuck = self.stuck + self.dt if stopped and not hazard else 0.0
        # time stopped at a predicted red; a flicker of the prediction does not restart it
        self.red_wait = (self.red_wait + self.dt * (hazard == "red_light")) if stopped else 0.0
        if self.creep_left <= 0 and (self.stuck > CREEP_AFTER or self.red_wait > RED_PATIENCE):
            self.creep_through_red = self.red_wait > RED_PATIENCE
            self.creep_left = RED_OVERRIDE if self.creep_through_red else CREEP_DURATION
            self.stuck = self.red_wait = 0.0
        if self.creep_left > 0 and self.creep_through_red and hazard == "red_light":
            hazard = ""
        creeping = self.creep_left > 0 and not hazard
        if self.creep_left > 0:
            self.creep_left -= self.dt
        if creeping:
            target = max(target, CREEP_SPEED)
        self.decision = Decision(target, angle, hazard, creeping)
        full_stop = (bool(hazard) and hazard_distance is None) or target < STOP_SPEED
        if full_stop or speed > OVERSPEED * target + 0.5:
            self.longitudinal.reset()
            return np.array([steer, 0.0, 1.0 if full_stop else 0.5], np.float32)
        ff = GRADE_GAIN * GRAVITY * math.sin(grade)
        accel = ACCEL_SCALE * self.longitudinal(target - speed) + ff
        if hazard:
            leader = Hazard(max(float(hazard_distance), 0.0), 0.0, IDM_LEADER[hazard])
            follow = idm_accel(speed, target, leader)
            if follow < accel - ff:
                if follow < -BRAKE_DEADBAND or (speed < HOLD_SPEED and follow < 0):
                    self.longitudinal.reset()
                    brake = 1.0 if speed < HOLD_SPEED else -follow / MAX_BRAKE_DECEL
                    return np.array([steer, 0.0, float(np.clip(brake, 0.0, 1.0))], np.float32)
                accel = follow + ff
        throttle = float(np.clip(accel / ACCEL_SCALE, 0.0, 0.75))
        return np.array([steer, throttle, 0.0], np.float32)
