"""Low-level controllers of the expert: pure pursuit for steering, a speed loop with feed-forward.

Both take the control period ``dt`` explicitly and are tuned from named time constants. The
speed loop inverts the ego's longitudinal model (:mod:`nmr_env.dynamics`): a desired
acceleration becomes the engine or brake command that produces it on the current grade, and a
slow integrator removes what the model misses.
"""

from __future__ import annotations

import math

import numpy as np

from nmr_env.dynamics import GRAVITY, STANDSTILL, VehicleParams

LOOKAHEAD_TIME = 0.9  # pure-pursuit look-ahead [s]
MIN_LOOKAHEAD = 4.0  # [m]
TAU_SPEED = 1.0  # time constant of speed-error correction [s]
TAU_INTEGRAL = 4.0  # integrator time constant [s]
INTEGRAL_LIMIT = 1.0  # bound of the integrated acceleration correction [m/s²]
HOLD_SPEED = 0.3  # below this speed a stop command holds the car on full brake [m/s]
LATERAL_ACCEL = 2.0  # comfortable lateral acceleration in curves [m/s²]
CURVE_DECEL = 2.0  # deceleration used to slow down ahead of a curve [m/s²]


def curve_speed_limit(
    points: np.ndarray,
    dist: np.ndarray,
    lateral_accel: float = LATERAL_ACCEL,
    decel: float = CURVE_DECEL,
) -> float:
    """Highest speed [m/s] from which every curve of a polyline ahead is taken comfortably.

    ``points`` ``(N, 2+)`` [m] is the track ahead (about 1 m apart: the route's lane centres, or
    a learned path with the car's position first); ``dist`` ``(N,)`` [m] is each point's
    distance ahead of the car along it (clipped at 0). The curvature ``κ`` at each interior point
    is its heading change per metre, smoothed over three points so that a single kink of the
    polyline does not dominate; the curve there allows ``√(lateral_accel / κ)``, and braking at
    ``decel`` from the returned speed reaches it by then. ``inf`` for fewer than three points.
    """
    pts = np.asarray(points, float)[:, :2]
    if len(pts) < 3:
        return math.inf
    d = np.diff(pts, axis=0)
    head = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    ds = np.maximum(np.linalg.norm(d, axis=1)[1:], 1e-3)
    kappa = np.abs(np.diff(head)) / ds
    kappa = np.convolve(kappa, np.ones(3) / 3, mode="same")
    v_curve = np.sqrt(lateral_accel / np.maximum(kappa, 1e-4))
    ahead = np.maximum(np.asarray(dist, float)[1 : 1 + len(kappa)], 0.0)
    n = len(ahead)  # shorter than kappa where dist is (a route's stretch runs into its end)
    return float(np.min(np.sqrt(v_curve[:n] ** 2 + 2 * decel * ahead)))


def pure_pursuit_steer(params: VehicleParams, aim_x: float, aim_y: float) -> float:
    """Normalised steer for an aim point ``(aim_x, aim_y)`` [m] in the ego's plan frame.

    The arc through the origin tangent to X that meets the aim point has curvature
    ``2 y / (x² + y²)``; the bicycle's steering angle for it is ``atan(κ L)``.
    """
    curvature = 2.0 * aim_y / max(aim_x * aim_x + aim_y * aim_y, 1e-6)
    delta = math.atan(curvature * params.wheelbase)
    return float(np.clip(delta / params.max_steer, -1.0, 1.0))


def lookahead_distance(speed: float) -> float:
    """Pure-pursuit look-ahead [m] at ``speed`` [m/s]."""
    return max(MIN_LOOKAHEAD, LOOKAHEAD_TIME * abs(speed))


class SpeedController:
    """Turns a desired acceleration into ``(throttle, brake)`` on a slope.

    Args:
        params: the ego's physical parameters (the model that is inverted).
        dt: control period [s].
    """

    def __init__(self, params: VehicleParams, dt: float) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.params = params
        self.dt = dt
        self.integral = 0.0  # [m/s²]

    def reset(self) -> None:
        """Forget the integrator."""
        self.integral = 0.0

    def track(self, speed: float, target: float) -> float:
        """Desired acceleration [m/s²] that closes the gap to ``target`` [m/s] in TAU_SPEED."""
        err = target - speed
        self.integral = float(
            np.clip(self.integral + err * self.dt / TAU_INTEGRAL, -INTEGRAL_LIMIT, INTEGRAL_LIMIT)
        )
        return err / TAU_SPEED + self.integral

    def command(self, speed: float, accel: float, pitch: float) -> tuple[float, float]:
        """``(throttle, brake)`` in [0, 1] giving acceleration ``accel`` [m/s²] at ``pitch`` [rad].

        ``pitch`` is the grade to compensate (the current one, or one blended with the grade
        ahead); gravity, rolling resistance and drag are fed forward.
        """
        p = self.params
        v = max(speed, 0.0)
        if accel <= 0.0 and v < HOLD_SPEED:
            self.integral = min(self.integral, 0.0)
            return 0.0, 1.0
        resist = GRAVITY * math.sin(pitch) + p.drag_coeff * v * v / p.mass
        if v >= STANDSTILL:
            resist += p.rolling_coeff * GRAVITY * math.cos(pitch)
        need = accel + resist  # net acceleration the engine (+) or the brake (-) must supply
        if need >= 0.0:
            engine = min(p.max_engine_force, p.max_power / max(v, 1e-3)) / p.mass
            return float(np.clip(need / engine, 0.0, 1.0)), 0.0
        return 0.0, float(np.clip(-need / p.max_brake_decel, 0.0, 1.0))
