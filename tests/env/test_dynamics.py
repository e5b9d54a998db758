import math

import numpy as np
import pytest

from nmr_env.dynamics import GRAVITY, EgoState, VehicleParams, step_ego
from nmr_env.terrain import Terrain

P = VehicleParams()
DT = 0.02


def _run(terrain, throttle, brake, seconds, steer=0.0, state=None):
    state = state or EgoState(0.0, 0.0, 0.0, 0.0)
    for _ in range(int(round(seconds / DT))):
        state = step_ego(state, steer, throttle, brake, terrain, P, DT)
    return state


def test_constant_throttle_on_flat_road_matches_closed_form():
    # Below P_max / F_max the engine force is constant:
    # dv/dt = A - c v², v = sqrt(A/c) tanh(sqrt(Ac) t).
    throttle, t = 0.5, 4.0
    a = throttle * P.max_engine_force / P.mass - P.rolling_coeff * GRAVITY
    c = P.drag_coeff / P.mass
    expected = math.sqrt(a / c) * math.tanh(math.sqrt(a * c) * t)
    state = _run(Terrain.flat(), throttle, 0.0, t)
    assert state.speed == pytest.approx(expected, rel=2e-3)
    assert state.x == pytest.approx(
        math.log(math.cosh(math.sqrt(a * c) * t)) / c, rel=1e-2
    )  # semi-implicit Euler: O(v dt) drift
    assert state.y == pytest.approx(0.0, abs=1e-9)


def test_rolls_back_on_a_known_grade():
    grade = 0.10
    terrain = Terrain(np.array([grade, 0.0]), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    theta = math.atan(grade)
    t = 2.0
    state = _run(terrain, 0.0, 0.0, t)  # heading +x = uphill, no throttle
    accel = -GRAVITY * (math.sin(theta) - P.rolling_coeff * math.cos(theta))
    assert state.speed == pytest.approx(accel * t, rel=3e-3)
    # The plan displacement is the along-slope one times cos(theta).
    assert state.x == pytest.approx(0.5 * accel * t**2 * math.cos(theta), rel=2e-2)


def test_brake_holds_the_car_on_a_grade():
    terrain = Terrain(np.array([0.12, 0.0]), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    state = _run(terrain, 0.0, 1.0, 3.0)
    assert state.speed == 0.0 and state.x == 0.0


def test_uphill_needs_more_throttle_than_flat():
    terrain = Terrain(np.array([0.08, 0.0]), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    flat = _run(Terrain.flat(), 0.4, 0.0, 3.0)
    up = _run(terrain, 0.4, 0.0, 3.0)
    assert up.speed < flat.speed - 1.5


def test_braking_stops_within_the_closed_form_distance():
    v0 = 10.0
    state = _run(Terrain.flat(), 0.0, 1.0, 3.0, state=EgoState(0.0, 0.0, 0.0, v0))
    assert state.speed == 0.0
    decel = P.max_brake_decel + P.rolling_coeff * GRAVITY
    assert state.x == pytest.approx(v0**2 / (2 * decel), rel=3e-2)


def test_positive_steer_turns_left_on_the_bicycle_circle():
    steer, v = 0.3, 5.0
    params = VehicleParams(rolling_coeff=0.0, drag_coeff=0.0)  # coasting keeps the speed
    state = EgoState(0.0, 0.0, 0.0, v)
    delta = steer * P.max_steer
    beta = math.atan(P.cg_to_rear * math.tan(delta) / P.wheelbase)
    yaw_rate = v * math.cos(beta) * math.tan(delta) / P.wheelbase
    for _ in range(50):
        state = step_ego(state, steer, 0.0, 0.0, Terrain.flat(), params, DT)
    assert state.speed == v
    assert state.yaw == pytest.approx(yaw_rate * 50 * DT, rel=1e-9)
    assert state.y > 0


def test_a_30_percent_descent_lengthens_braking_by_gravity_along_the_road():
    # heading -x down a 30 % grade: gravity adds g·sin θ (2.8 m/s²) along the road
    grade, v0 = 0.30, 10.0
    terrain = Terrain(np.array([grade, 0.0]), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    theta = math.atan(grade)
    start = EgoState(0.0, 0.0, math.pi, v0)
    state = _run(terrain, 0.0, 1.0, 4.0, state=start)
    assert state.speed == 0.0
    decel = P.max_brake_decel + P.rolling_coeff * GRAVITY * math.cos(theta)
    decel -= GRAVITY * math.sin(theta)
    along = -state.x / math.cos(theta)  # plan distance back to the distance along the slope
    assert along == pytest.approx(v0**2 / (2 * decel), rel=3e-2)
    level = _run(Terrain.flat(), 0.0, 1.0, 3.0, state=EgoState(0.0, 0.0, 0.0, v0))
    assert along > 1.4 * level.x


def test_negative_throttle_is_the_reverse_gear():
    # from rest on the flat: dv/dt = -(F_max / m) |throttle| + c_rr g (the engine backwards)
    throttle, t = -0.5, 1.0
    a = throttle * P.max_engine_force / P.mass + P.rolling_coeff * GRAVITY
    state = _run(Terrain.flat(), throttle, 0.0, t)
    drag = P.drag_coeff * state.speed**2 / P.mass  # at most 4e-3 m/s² at 1.9 m/s
    assert state.speed == pytest.approx(a * t, abs=drag * t)
    assert state.x == pytest.approx(a * t**2 / 2, rel=2e-2)
    # rolling forwards, the reverse gear first stops the car (never through zero in a step)
    # (from 2 m/s at -4.12 m/s²: stopped after 0.49 s and 0.49 m, then about 0.1 s backwards)
    state = _run(Terrain.flat(), -1.0, 0.0, 0.6, state=EgoState(0.0, 0.0, 0.0, 2.0))
    assert -0.5 < state.speed < 0.0 and 0.40 < state.x < 0.49
