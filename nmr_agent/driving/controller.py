"""The closed-loop controller shared by the NMR and planar agents (after TransFuser's PIDs).

From four waypoints (ego frame [m], 0.5 s apart) to ``(steer, throttle, brake)``:

* **lateral**: a PID on the heading error to the aim point (the mean of the first two
  waypoints), positive to the left;
* **longitudinal**: the target speed is the speed the plan reaches, the mean spacing of its last
  :data:`SPEED_SEGMENTS` waypoint segments over 0.5 s (the mean over the whole plan lags behind an
  expert that accelerates from a stop), capped; a PID on
  the speed error gives the acceleration command, plus a grade feed-forward ``g·sin(θ)`` from the
  road ahead when the agent predicts a surface (NMR); brake when the target is (nearly) zero, when
  the ego is much faster than the target, or when a hazard is flagged;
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

from nmr_env.dynamics import GRAVITY
from nmr_env.labels import LABEL_DT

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
    """

    def __init__(self, dt: float) -> None:
        self.dt = dt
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
        self, waypoints: np.ndarray, speed: float, hazard: str = "", grade: float = 0.0
    ) -> np.ndarray:
        """``(steer, throttle, brake)`` for ``waypoints`` ``(H, 3)`` at ``speed`` [m/s].

        ``hazard`` (``"red_light"``, ``"obstacle"`` or empty) forces braking; ``grade`` [rad] is
        the predicted road pitch ahead relative to the body (0 for planar).
        """
        wp = np.asarray(waypoints, np.float64)
        aim = wp[:2, :2].mean(0)
        angle = math.atan2(aim[1], max(aim[0], 1e-3))
        steer = float(np.clip(self.lateral(angle), -1.0, 1.0))
        spacing = np.linalg.norm(np.diff(np.vstack([np.zeros(2), wp[:, :2]]), axis=0), axis=1)
        target = float(min(np.mean(spacing[-SPEED_SEGMENTS:]) / LABEL_DT, MAX_SPEED))
        stopped = abs(speed) < 0.1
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
        brake = bool(hazard) or target < STOP_SPEED or speed > OVERSPEED * target + 0.5
        if brake:
            self.longitudinal.reset()
            return np.array([steer, 0.0, 1.0 if hazard or target < STOP_SPEED else 0.5], np.float32)
        accel = ACCEL_SCALE * self.longitudinal(target - speed) + GRADE_GAIN * GRAVITY * math.sin(
            grade
        )
        throttle = float(np.clip(accel / ACCEL_SCALE, 0.0, 0.75))
        return np.array([steer, throttle, 0.0], np.float32)
