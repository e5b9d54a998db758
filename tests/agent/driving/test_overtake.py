"""The learned agents' pass of a stalled car (nmr_agent.driving.overtake)."""

import math

import numpy as np
import pytest

from expert.autopilot import STANDSTILL_GAP
from nmr_agent.driving.config import VEHICLE, DrivingConfig
from nmr_agent.driving.controller import WaypointController
from nmr_agent.driving.overtake import Odometry, Overtake, lane_polyline
from nmr_agent.driving.queries import along, first_dense
from nmr_agent.driving.rules import HeadReading

DT = 0.1
CFG = DrivingConfig(pass_after=2.0)
FRONT = CFG.front
STRAIGHT = np.stack([np.arange(1.0, 11.0), np.zeros(10), np.zeros(10)], -1)  # the model's path


def _world(car_from=8.0, car_length=4.0, oncoming_at=None, behind=False):
    """Occupancy of a straight street: a car standing ``car_from`` m ahead of the bumper.

    ``oncoming_at``: label time from which an oncoming car fills the left lane; ``behind``: a
    car right behind the ego.
    """

    def occupied(points, t):
        x, y = points[:, 0], points[:, 1]
        s0 = FRONT + car_from
        hit = (abs(y) < 1.0) & (x >= s0) & (x <= s0 + car_length)
        if oncoming_at is not None:
            hit |= (abs(y - 3.5) < 1.2) & (x > 20.0) & (t >= oncoming_at)
        if behind:
            hit |= (abs(y) < 1.0) & (x < -FRONT) & (x > -FRONT - 3.0)
        return hit

    return occupied


def _stand(o, occupied, seconds, light_line=None):
    for _ in range(round(seconds / DT)):
        o.advance(0.0)
        o.update(0.0, light_line, STRAIGHT, occupied)


def test_first_dense_needs_enough_samples_within_the_window():
    assert first_dense(np.array([]), 1.0, 2) is None
    assert first_dense(np.array([5.0, 9.0]), 1.0, 2) is None  # two strays
    assert first_dense(np.array([9.0, 3.0, 3.5, 7.0]), 1.0, 2) == 3.0


def test_odometry_follows_the_kinematic_bicycle_round_a_circle():
    odo = Odometry(DT)
    odo.steer = 0.5
    delta = 0.5 * VEHICLE.max_steer
    beta = math.atan(VEHICLE.cg_to_rear * math.tan(delta) / VEHICLE.wheelbase)
    radius = VEHICLE.wheelbase / (math.cos(beta) * math.tan(delta))
    steps = round(2 * math.pi * radius / (5.0 * DT))
    for _ in range(steps):
        odo.advance(5.0)
    assert odo.yaw == pytest.approx(2 * math.pi, abs=0.05)
    assert math.hypot(odo.x, odo.y) < 0.3  # round the circle to where it started
    odo.reset()
    odo.advance(10.0)  # 1 m straight ahead
    assert odo.to_ego(np.array([[3.0, 1.0, 0.0]]))[0] == pytest.approx([2.0, 1.0, 0.0])


def test_lane_and_points_across_it():
    lane = lane_polyline(STRAIGHT, 30.0)
    assert lane[-1, 0] == pytest.approx(30.0)
    assert along(lane, np.array([12.0]), 3.5)[0] == pytest.approx([12.0, 3.5, 0.0])
    assert lane_polyline(None, 5.0)[-1, :2] == pytest.approx([5.0, 0.0])


def test_a_pass_starts_after_the_wait_and_moves_the_plan_one_lane_left():
    o = Overtake(CFG, DT, horizon=4)
    occupied = _world()
    _stand(o, occupied, 1.5)
    assert not o.passing and o.holding  # not yet: pass_after is 2 s; held meanwhile
    _stand(o, occupied, 0.6)
    assert o.passing and not o.holding
    rear = FRONT + 8.0
    assert o.plan.out1 == pytest.approx(rear - CFG.pass_clear_before)
    # measured on the 0.5 m samples: the car's 4 m, to within a sample
    length = o.plan.back0 - rear - CFG.pass_clear_after
    assert length == pytest.approx(4.0, abs=CFG.obstacle_step + 1e-9)
    wp, path = o.reshape(np.zeros((4, 3)), STRAIGHT)
    assert wp[:, 0] == pytest.approx(CFG.pass_speed * 0.5 * np.arange(1, 5))
    assert 0 < path[0, 1] < path[-1, 1] <= CFG.pass_lane + 1e-9  # ramping out to the left
    for _ in range(round(rear / (CFG.pass_speed * DT))):  # on, straight, beside the car
        o.advance(CFG.pass_speed)
    wp, _ = o.reshape(np.zeros((4, 3)), STRAIGHT)
    assert wp[0, 1] == pytest.approx(CFG.pass_lane)
    for _ in range(round(o.plan.back1 / (CFG.pass_speed * DT))):
        o.advance(CFG.pass_speed)
    assert not o.passing  # driven: back in the lane's plan
    wp0 = np.ones((4, 3))
    assert o.reshape(wp0, STRAIGHT)[0] is wp0


def test_no_pass_into_an_oncoming_car_a_queue_or_a_long_obstacle():
    o = Overtake(CFG, DT, horizon=4)
    o.update(0.0, None, STRAIGHT, lambda p, t: np.zeros(len(p), bool))  # nothing ahead
    assert not o.holding
    _stand(o, _world(oncoming_at=3), 5.0)  # the forecast sees it come at t = 1.5 s
    assert not o.passing
    o.reset()
    _stand(o, _world(car_length=20.0), 5.0)  # longer than pass_max_length: a queue
    assert not o.passing
    o.reset()
    _stand(o, _world(), 5.0, light_line=15.0)  # a stop predicted within the pass
    assert not o.passing
    _stand(o, _world(), CFG.red_patience)  # ... but none lasts that long
    assert o.passing
    never = Overtake(DrivingConfig(), DT, horizon=4)  # pass_after 0 (the default): never
    _stand(never, _world(), 60.0)
    assert not never.passing


def test_too_near_it_backs_up_first_unless_the_lane_behind_is_taken():
    cfg = CFG.with_changes({"pass_min_gap": 6.0})
    o = Overtake(cfg, DT, horizon=4)
    _stand(o, _world(car_from=3.0), 2.1)
    assert o.reversing and not o.passing
    steps = 0
    while (action := o.reverse_action(-1.0)) is not None:
        assert action[1] == pytest.approx(-0.5) and action[0] == 0.0  # straight back
        o.advance(-1.0)
        steps += 1
    assert steps * 1.0 * DT == pytest.approx(cfg.pass_min_gap + 1.0 - 3.0, abs=0.15)
    _stand(o, _world(car_from=7.0), 0.1)  # stands again: the wait is kept
    assert o.passing
    o = Overtake(cfg, DT, horizon=4)
    _stand(o, _world(car_from=3.0, behind=True), 2.1)
    assert o.passing and not o.reversing  # no room behind: from where it stands
    o = Overtake(CFG, DT, horizon=4)  # pass_min_gap 0 (the default): never backs up
    _stand(o, _world(car_from=3.0), 2.1)
    assert o.passing


def test_the_obstacle_gap_moves_the_standstill_back_and_the_passed_car_is_no_actor():
    # the IDM stands its leader's s0 behind it: the obstacle's leader comes nearer by the gap
    for gap in (STANDSTILL_GAP["vehicle"], 8.0):
        leader = WaypointController(DT, DrivingConfig(obstacle_gap=gap))._leader("obstacle", 20.0)
        standing = 20.0 - (leader.distance - STANDSTILL_GAP[leader.kind])  # when it stops
        assert standing == pytest.approx(gap)
    red = WaypointController(DT, DrivingConfig(obstacle_gap=8.0))._leader("red_light", 20.0)
    assert red.distance == 20.0  # a stop line keeps its own gap
    heads = HeadReading(np.array([1.0, 0, 0, 0]), 20.0, np.array([0.1, 0.1, 0.3, 0.5]))
    calm = heads.without_actors()
    assert calm.actor_p == 0.0 and calm.brake[0] == pytest.approx(0.9)
    assert calm.brake.sum() == pytest.approx(1.0) and heads.actor_p == pytest.approx(0.8)
