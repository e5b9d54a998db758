import numpy as np
import pytest

from nmr_agent.driving.controller import CREEP_AFTER, PID, RED_PATIENCE, WaypointController
from nmr_env.dynamics import VehicleParams, longitudinal_accel


def _straight(speed, lateral=0.0):
    t = np.arange(1, 5) * 0.5
    return np.stack([speed * t, np.full(4, lateral) * t / 2, np.zeros(4)], -1)


def test_straight_waypoints_give_zero_steer():
    c = WaypointController(0.1)
    assert c.control(_straight(5.0), 5.0)[0] == pytest.approx(0.0)


def test_waypoints_to_the_left_steer_left():
    c = WaypointController(0.1)
    assert c.control(_straight(5.0, 2.0), 5.0)[0] > 0.05
    c.reset()
    assert c.control(_straight(5.0, -2.0), 5.0)[0] < -0.05


def test_target_speed_from_waypoint_spacing_is_reached():
    params, dt = VehicleParams(), 0.1
    c = WaypointController(dt)
    v = 0.0
    for _ in range(300):
        _, throttle, brake = c.control(_straight(6.0), v)
        v = max(0.0, v + longitudinal_accel(params, v, throttle, brake, 0.0) * dt)
    assert v == pytest.approx(6.0, abs=0.3)


def test_hazard_brakes_and_stopped_waypoints_hold():
    c = WaypointController(0.1)
    assert c.control(_straight(6.0), 6.0, hazard="red_light")[2] == 1.0
    assert c.control(_straight(0.05), 0.0)[2] == 1.0


def test_creep_after_being_stuck_behind_nothing():
    c = WaypointController(0.1)
    actions = [c.control(_straight(0.05), 0.0) for _ in range(200)]
    assert any(a[1] > 0 for a in actions)  # it creeps eventually
    assert not any(a[1] > 0 for a in actions[: int(CREEP_AFTER / 0.1) - 1])  # not before
    c.reset()
    held = [c.control(_straight(0.05), 0.0, hazard="obstacle") for _ in range(800)]
    assert all(a[1] == 0 for a in held)  # never into a flagged obstacle


def test_a_red_held_past_any_real_red_phase_is_overridden_by_a_creep():
    c = WaypointController(0.1)
    n = int(RED_PATIENCE / 0.1)
    actions = [c.control(_straight(0.05), 0.0, hazard="red_light") for _ in range(n + 10)]
    assert all(a[1] == 0 and a[2] == 1.0 for a in actions[: n - 1])
    assert any(a[1] > 0 for a in actions[n:]) and c.decision.creeping


def test_target_speed_follows_the_plan_accelerating_from_a_stop():
    t = np.arange(1, 5) * 0.5
    accelerating = np.stack([t**2, np.zeros(4), np.zeros(4)], -1)  # 2 m/s² from rest
    c = WaypointController(0.1)
    c.control(accelerating, 0.0)
    assert c.decision.target_speed == pytest.approx(3.0)  # speed over the last second


def test_pid_integrates_and_takes_dt():
    pid = PID(1.0, 1.0, 0.0, 0.1)
    out = [pid(1.0) for _ in range(10)]
    assert out[-1] > out[0] > 1.0
    with pytest.raises(ValueError, match="dt"):
        PID(1, 0, 0, 0.0)


def test_path_checks_flag_a_red_zone_within_stopping_range_unless_green_outvotes_it():
    from nmr_agent.driving.learned import LearnedAgent
    from nmr_env.labels import GREEN_LIGHT, OBSTACLE, RED_LIGHT, ROAD

    x = np.repeat(np.arange(1.0, 33.0, 2.0), 3)
    points = np.stack([x, np.tile([-1.0, 0.0, 1.0], 16), np.zeros_like(x)], -1)
    classes = np.full(len(x), ROAD)
    classes[:2] = RED_LIGHT  # at 1 m: the ego stands in the stop zone
    assert LearnedAgent._hazard(points, classes, 0.0) == "red_light"
    far = np.roll(classes, 18)  # the red zone 12 m further on: out of reach at rest, not at 9 m/s
    assert LearnedAgent._hazard(points, far, 0.0) == ""
    assert LearnedAgent._hazard(points, far, 9.0) == "red_light"
    classes[2:5] = GREEN_LIGHT
    assert LearnedAgent._hazard(points, classes, 0.0) == ""
    classes[:] = ROAD
    classes[:3] = OBSTACLE  # under the ego's own body: not an obstacle ahead
    assert LearnedAgent._hazard(points, classes, 0.0) == ""
    classes[3:5] = OBSTACLE  # at 3 m
    assert LearnedAgent._hazard(points, classes, 0.0) == "obstacle"
