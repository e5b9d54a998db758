"""The closed-loop controller shared by the NMR and planar agents (after TransFuser's PIDs).

From four waypoints (ego frame [m], 0.5 s apart) to ``(steer, throttle, brake)``:

* **lateral**: a PID on the heading error to the aim point (the mean of the first two
  waypoints), positive to the left; given a path (a model with a path head), the expert's own
  law instead: pure pursuit on the point of the path at the expert's look-ahead
  (:func:`path_aim`), which does not shrink onto the car when it slows as the waypoints do;
* **longitudinal**: the target speed is the speed the plan reaches, the mean spacing of its last
  ``speed_segments`` waypoint segments over 0.5 s (the mean over the whole plan lags behind an
  expert that accelerates from a stop), capped; a PID on
  the speed error gives the acceleration command, plus a grade feed-forward ``g·sin(θ)`` from the
  road ahead when the agent predicts a surface (NMR) and, with ``slope_observer``, the
  resistance observed from the car's own speed response (:class:`SlopeObserver`: the slope
  under the car, relative to gravity); brake when the target is (nearly) zero or
  when the ego is much faster than the target;
* **hazards**: a flagged hazard with its distance along the path becomes the standing leader of
  the expert's Intelligent Driver Model (:func:`expert.autopilot.idm_accel`), which caps the
  acceleration, so the car slows behind it and stops short of it instead of braking in full at
  first sight; a hazard without a distance brakes in full;
* **creep** (:class:`~nmr_agent.driving.rules.Creep`, decided by the agent): a creeping car's
  target speed is at least the creep speed.

Every controller takes ``dt`` explicitly; every number comes from the
:class:`~nmr_agent.driving.config.DrivingConfig`.
"""

from __future__ import annotations

import math

import numpy as np

from expert.autopilot import STANDSTILL_GAP, idm_accel
from expert.controllers import lookahead_distance, pure_pursuit_steer
from expert.hazards import Hazard
from nmr_agent.driving.config import DEFAULT, VEHICLE, DrivingConfig
from nmr_env.agent import ControlTerms
from nmr_env.dynamics import GRAVITY
from nmr_env.labels import LABEL_DT, PATH_SPACING

#: Leader kind of the car-following law for each flagged hazard (its standstill gap s0).
IDM_LEADER = {"red_light": "red_light", "obstacle": "vehicle"}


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
    waypoints: np.ndarray, target_point: np.ndarray | None, cfg: DrivingConfig = DEFAULT
) -> float:
    """Heading correction [rad] that steers the plan back onto the route's next target.

    The route's sparse targets lie on the lane centres. Where the next target is ahead and
    nearly in line with the plan (between ``cfg.route_min_x`` and ``cfg.route_max_x`` ahead,
    within ``cfg.route_max_miss`` [m] of the plan, extended straight past its end), the plan's
    lateral miss ``e`` at the target's distance ``x`` turns the aim by
    ``cfg.route_gain · atan(e / x)``: a plan that only holds the car's heading (the clone's copy
    of its own motion) no longer lets it drift out of its lane. Turns, where the target lies off
    the plan, are left to the plan.
    """
    if target_point is None:
        return 0.0
    tx, ty = float(target_point[0]), float(target_point[1])
    if not cfg.route_min_x <= tx <= cfg.route_max_x:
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
    if abs(miss) > cfg.route_max_miss:
        return 0.0
    return cfg.route_gain * math.atan2(miss, tx)


class PID:
    """A PID with a leaky integrator that remembers ``window`` seconds of error.

    Args:
        kp, ki, kd: gains.
        dt: control period [s].
        window: the integrator's memory [s].
    """

    def __init__(self, kp: float, ki: float, kd: float, dt: float, window: float = 2.0) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.kp, self.ki, self.kd, self.dt, self.window = kp, ki, kd, dt, window
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and the derivative memory."""
        self.integral = 0.0
        self.previous: float | None = None

    def __call__(self, error: float) -> float:
        """The control for ``error``."""
        decay = math.exp(-self.dt / self.window)
        self.integral = decay * self.integral + error * self.dt
        deriv = 0.0 if self.previous is None else (error - self.previous) / self.dt
        self.previous = error
        return self.kp * error + self.ki * self.integral + self.kd * deriv


class SlopeObserver:
    """The resistance to the car's motion [m/s²] seen from its own speed and throttle.

    After a step with throttle ``τ`` and no brake, the car's acceleration is about
    ``τ · accel_scale − d`` with ``d = g·sin(θ) + rolling + drag`` (:mod:`nmr_env.dynamics`,
    engine force-limited below 15 m/s); ``d`` observed as ``τ · accel_scale − Δv / dt`` is
    low-passed with time constant ``tau``. Steps that braked say nothing (the brake's force
    depends on the motion) and keep the estimate.

    Args:
        dt: control period [s].
        accel_scale: acceleration of throttle = 1 [m/s²].
        tau: time constant [s].
    """

    def __init__(self, dt: float, accel_scale: float, tau: float) -> None:
        self.dt, self.accel_scale, self.gain = dt, accel_scale, min(dt / tau, 1.0)
        self.reset()

    def reset(self) -> None:
        """Forget the estimate and the last step."""
        self.resistance = 0.0
        self.last: tuple[float, float, float] | None = None  # speed, throttle, brake

    def update(self, speed: float) -> float:
        """The estimate [m/s²] after observing ``speed`` [m/s] (signed) now."""
        if self.last is not None and self.last[2] == 0.0:
            v0, throttle, _ = self.last
            seen = throttle * self.accel_scale - (speed - v0) / self.dt
            self.resistance += self.gain * (seen - self.resistance)
        return self.resistance

    def record(self, speed: float, action: np.ndarray) -> None:
        """The step's ``speed`` [m/s] and ``(steer, throttle, brake)`` command."""
        self.last = (float(speed), float(action[1]), float(action[2]))


class WaypointController:
    """Waypoints + the hazard to follow → ``(steer, throttle, brake)`` and its terms.

    Args:
        dt: control period [s].
        cfg: the driving stack's numbers.
    """

    def __init__(self, dt: float, cfg: DrivingConfig = DEFAULT) -> None:
        self.dt, self.cfg = dt, cfg
        w = cfg.integral_window
        self.lateral = PID(cfg.steer_kp, cfg.steer_ki, cfg.steer_kd, dt, w)
        self.longitudinal = PID(cfg.speed_kp, cfg.speed_ki, cfg.speed_kd, dt, w)
        self.slope = SlopeObserver(dt, cfg.accel_scale, cfg.observer_tau)
        self.reset()

    def reset(self) -> None:
        """Start a new route."""
        self.lateral.reset()
        self.longitudinal.reset()
        self.slope.reset()

    def control(
        self, waypoints: np.ndarray, speed: float, *args, **kwargs
    ) -> tuple[np.ndarray, ControlTerms]:
        """:meth:`_control`, with the slope observer (``slope_observer``) fed its result."""
        resistance = self.slope.update(speed) if self.cfg.slope_observer else 0.0
        action, terms = self._control(waypoints, speed, *args, resistance=resistance, **kwargs)
        self.slope.record(speed, action)
        return action, terms

    def overridden(self) -> None:
        """The last step's action was not the controller's (a back-off's reverse gear).

        The slope observer learns nothing from that step and keeps its estimate.
        """
        self.slope.last = None

    def _control(
        self,
        waypoints: np.ndarray,
        speed: float,
        hazard: str = "",
        grade: float = 0.0,
        hazard_distance: float | None = None,
        target_point: np.ndarray | None = None,
        path: np.ndarray | None = None,
        creeping: bool = False,
        speed_limit: float = math.inf,
        resistance: float = 0.0,
        limit_brake: float | None = None,
    ) -> tuple[np.ndarray, ControlTerms]:
        """``(steer, throttle, brake)`` for ``waypoints`` ``(H, 3)`` at ``speed`` [m/s], and terms.

        ``hazard`` (``"red_light"``, ``"obstacle"`` or empty) at ``hazard_distance`` [m] from the
        front bumper along the path is followed with the IDM (in full braking when no distance
        is given); ``grade`` [rad] is the predicted road pitch ahead relative to the body (0 for
        planar); ``target_point`` (ego frame [m]), the route's next target, corrects the aim
        where the plan misses it (:func:`route_correction`). Given ``path`` ``(P, 3)`` (ego frame
        [m], the route's lane centre ahead), the car steers by pure pursuit on it
        (:func:`path_aim`) instead, without the route correction. ``creeping`` raises the
        target speed to the creep speed (:class:`~nmr_agent.driving.rules.Creep`).
        ``speed_limit`` [m/s] caps the target speed (:func:`~.surface.sight_speed_limit`), braked
        down to with ``limit_brake`` where it sets it (``None``: ``overspeed_brake``);
        ``resistance`` [m/s²] (:class:`SlopeObserver`) joins the grade's feed-forward.
        """
        cfg = self.cfg
        wp = np.asarray(waypoints, np.float64)
        steer, aim, angle = self._lateral(wp, speed, target_point, path)
        target, capped = self._target_speed(wp, speed_limit, creeping)
        terms = {"target_speed": target, "speed_limit": speed_limit,
                 "aim": (float(aim[0]), float(aim[1])), "aim_angle": angle}  # fmt: skip
        full_stop = (bool(hazard) and hazard_distance is None) or target < cfg.stop_speed
        if full_stop or speed > cfg.overspeed * target + cfg.overspeed_margin:
            self.longitudinal.reset()
            over = limit_brake if capped and limit_brake is not None else cfg.overspeed_brake
            brake = 1.0 if full_stop else over
            mode = "full_stop" if full_stop else "overspeed"
            return np.array([steer, 0.0, brake], np.float32), ControlTerms(**terms, mode=mode)
        ff = cfg.grade_gain * GRAVITY * math.sin(grade) + resistance
        accel = cfg.accel_scale * self.longitudinal(target - speed) + ff
        terms["feedforward"], mode = ff, "drive"
        if hazard:
            leader = self._leader(hazard, float(hazard_distance))
            follow = idm_accel(speed, target, leader)
            terms["follow_accel"] = follow
            held = self._held_at_red(hazard, speed, float(hazard_distance))
            if held or follow < accel - ff:
                if held or follow < -cfg.brake_deadband or (speed < cfg.hold_speed and follow < 0):
                    self.longitudinal.reset()
                    hold = speed < cfg.hold_speed
                    brake = 1.0 if hold else -follow / cfg.max_brake_decel
                    action = np.array([steer, 0.0, float(np.clip(brake, 0.0, 1.0))], np.float32)
                    return action, ControlTerms(**terms, mode="hazard_brake")
                accel, mode = follow + ff, "follow"
        throttle = float(np.clip(accel / cfg.accel_scale, 0.0, cfg.max_throttle))
        return np.array([steer, throttle, 0.0], np.float32), ControlTerms(**terms, mode=mode)

    def _target_speed(
        self, wp: np.ndarray, speed_limit: float, creeping: bool
    ) -> tuple[float, bool]:
        """``(target speed [m/s], whether speed_limit set it)`` of the waypoints ``wp``.

        From the last ``speed_segments`` waypoint spacings, capped at ``max_speed`` and
        ``speed_limit``; a creep raises it to ``creep_speed``.
        """
        cfg = self.cfg
        spacing = np.linalg.norm(np.diff(np.vstack([np.zeros(2), wp[:, :2]]), axis=0), axis=1)
        target = float(min(np.mean(spacing[-cfg.speed_segments :]) / LABEL_DT, cfg.max_speed))
        capped = speed_limit < target
        target = min(target, speed_limit)
        return (max(target, cfg.creep_speed) if creeping else target), capped

    def _leader(self, hazard: str, distance: float) -> Hazard:
        """The IDM's standing leader for ``hazard`` at ``distance`` [m] from the bumper.

        An obstacle's is moved nearer so that the car stands ``obstacle_gap`` behind it.
        """
        kind = IDM_LEADER[hazard]
        if hazard == "obstacle":
            distance -= self.cfg.obstacle_gap - STANDSTILL_GAP[kind]
        return Hazard(max(distance, 0.0), 0.0, kind)

    def _held_at_red(self, hazard: str, speed: float, distance: float) -> bool:
        """Stopped at a predicted red's line (``distance`` [m]): held, not crept on.

        Only with ``red_hold_gap`` > 0: below ``hold_speed`` within the IDM's standstill gap
        plus ``red_hold_gap`` of the line.
        """
        cfg = self.cfg
        return (
            hazard == "red_light"
            and cfg.red_hold_gap > 0
            and speed < cfg.hold_speed
            and distance <= STANDSTILL_GAP["red_light"] + cfg.red_hold_gap
        )

    def _lateral(
        self,
        wp: np.ndarray,
        speed: float,
        target_point: np.ndarray | None,
        path: np.ndarray | None,
    ) -> tuple[float, np.ndarray, float]:
        """``(steer, aim point, aim angle [rad])``: pure pursuit on ``path``, else the PID."""
        if path is not None:
            aim = path_aim(path, speed)
            angle = math.atan2(aim[1], max(aim[0], 1e-3))
            return pure_pursuit_steer(VEHICLE, float(aim[0]), float(aim[1])), aim, angle
        aim = wp[:2, :2].mean(0)
        angle = math.atan2(aim[1], max(aim[0], 1e-3)) + route_correction(wp, target_point, self.cfg)
        return float(np.clip(self.lateral(angle), -1.0, 1.0)), aim, angle
