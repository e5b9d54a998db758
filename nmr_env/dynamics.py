"""Ego dynamics: a kinematic bicycle on the terrain with grade-aware longitudinal forces.

Longitudinal (along the body X axis, speed ``v`` [m/s], negative when rolling back)::

    m dv/dt = F_engine(throttle, v) - F_brake(brake) - F_roll - c_drag v|v| - m g sin(θ)

with ``θ`` the pitch of the body on the surface (positive nose-up), so uphill needs throttle and
downhill needs brake. ``F_engine = throttle · min(F_max, P_max / |v|)`` (force-limited at low
speed, power-limited above ``P_max / F_max``); brake and rolling resistance act against the
motion and, at standstill, hold the car like static friction up to their maximum. A negative
throttle is the reverse gear: the engine force acts backwards (``F_engine < 0``), so a car
rolling forwards slows to a stop and then backs up. Lateral: the
kinematic bicycle with slip angle ``β = atan(l_r tan δ / L)`` about the centre of gravity, the
steering angle ``δ = steer · δ_max`` (positive steer turns left, i.e. counter-clockwise about
world z; CARLA's action ranges, the right-handed sign of the ego frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from nmr_env.terrain import Heightfield

GRAVITY = 9.81  # [m/s²]
#: Bounds of the controls ``(steer, throttle, brake)``: throttle < 0 is the reverse gear.
ACTION_LOW = (-1.0, -1.0, 0.0)
ACTION_HIGH = (1.0, 1.0, 1.0)
STANDSTILL = 0.05  # below this speed [m/s] static friction may hold the car


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the ego car (a mid-size saloon).

    Attributes:
        mass: [kg].
        wheelbase: axle distance L [m].
        cg_to_rear: centre of gravity to rear axle l_r [m].
        max_steer: steering angle at steer = 1 [rad].
        max_engine_force: traction limit F_max [N].
        max_power: engine power P_max [W].
        max_brake_decel: deceleration at brake = 1 [m/s²].
        rolling_coeff: rolling resistance coefficient c_rr.
        drag_coeff: ½ ρ C_d A [kg/m].
        size: ``(length, width, height)`` of the body box [m].
    """

    mass: float = 1500.0
    wheelbase: float = 2.8
    cg_to_rear: float = 1.4
    max_steer: float = 0.6
    max_engine_force: float = 6000.0
    max_power: float = 90e3
    max_brake_decel: float = 8.0
    rolling_coeff: float = 0.012
    drag_coeff: float = 0.42
    size: tuple[float, float, float] = (4.6, 1.9, 1.5)


@dataclass
class EgoState:
    """Planar state of the ego.

    Attributes:
        x: world x of the centre of gravity's ground point [m].
        y: world y [m].
        yaw: heading in the plan, counter-clockwise from world x [rad].
        speed: along the body X axis [m/s] (negative: rolling backwards).
    """

    x: float
    y: float
    yaw: float
    speed: float = 0.0


def pitch_on(terrain: Heightfield, x: float, y: float, yaw: float) -> float:
    """Pitch [rad] of a car heading ``yaw`` at ``(x, y)``: positive nose-up."""
    hx, hy = terrain.gradient(x, y)
    grade = float(hx) * math.cos(yaw) + float(hy) * math.sin(yaw)
    return math.atan(grade)


def longitudinal_accel(
    params: VehicleParams, speed: float, throttle: float, brake: float, pitch: float
) -> float:
    """Acceleration [m/s²] along body X for the given controls on a slope of ``pitch`` [rad].

    ``throttle`` in ``[-1, 1]`` (negative: the reverse gear, the engine force backwards).
    At standstill, brake and rolling resistance hold the car (acceleration 0) unless drive and
    gravity together exceed them; then it starts to move in the direction of the net force.
    """
    m = params.mass
    engine = throttle * min(params.max_engine_force, params.max_power / max(abs(speed), 1e-3))
    drive = engine / m - GRAVITY * math.sin(pitch) - params.drag_coeff * speed * abs(speed) / m
    resist = brake * params.max_brake_decel + params.rolling_coeff * GRAVITY * math.cos(pitch)
    if abs(speed) < STANDSTILL:
        if abs(drive) <= resist:
            return 0.0
        return drive - math.copysign(resist, drive)
    return drive - math.copysign(resist, speed)


def step_ego(
    state: EgoState,
    steer: float,
    throttle: float,
    brake: float,
    terrain: Heightfield,
    params: VehicleParams,
    dt: float,
) -> EgoState:
    """Integrate the ego over ``dt`` [s] (semi-implicit Euler) under constant controls."""
    pitch = pitch_on(terrain, state.x, state.y, state.yaw)
    acc = longitudinal_accel(params, state.speed, throttle, brake, pitch)
    if abs(state.speed) < STANDSTILL and acc == 0.0:
        v_new = 0.0  # held by brake / rolling resistance
    else:
        v_new = state.speed + acc * dt
        if v_new * state.speed < 0.0:
            v_new = 0.0  # the car stops before it can reverse; the next step decides
    delta = steer * params.max_steer
    beta = math.atan(params.cg_to_rear * math.tan(delta) / params.wheelbase)
    v_plan = v_new * math.cos(pitch)  # horizontal component of the body-X speed
    x = state.x + v_plan * math.cos(state.yaw + beta) * dt
    y = state.y + v_plan * math.sin(state.yaw + beta) * dt
    yaw = state.yaw + v_plan * math.cos(beta) * math.tan(delta) / params.wheelbase * dt
    return EgoState(x, y, math.atan2(math.sin(yaw), math.cos(yaw)), v_new)
