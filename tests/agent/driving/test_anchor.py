"""The plan turned onto the route's next target (nmr_agent.driving.anchor)."""

import math

import numpy as np
import pytest

from nmr_agent.driving.anchor import anchor_turn, crossing, rotate, route_anchor
from nmr_agent.driving.config import DEFAULT, DrivingConfig

CFG = DEFAULT  # the shipped stack: anchor_reach 15 m
STRAIGHT = np.stack([np.arange(1.0, 11.0), np.zeros(10), np.zeros(10)], -1)  # 10 m ahead


def test_crossing_on_the_path_and_past_its_end():
    assert crossing(STRAIGHT, 5.5) == pytest.approx([5.5, 0.0])
    assert crossing(STRAIGHT, 14.0) == pytest.approx([14.0, 0.0])  # extended straight
    # a 45° line: the crossing of the circle of radius 3 lies at 3 (cos 45°, sin 45°)
    diag = np.stack([np.arange(1.0, 5.0), np.arange(1.0, 5.0)], -1)
    assert crossing(diag, 3.0) == pytest.approx([3 / math.sqrt(2)] * 2)


def test_no_turn_where_the_plan_meets_the_target_or_it_is_out_of_reach():
    assert anchor_turn(STRAIGHT, STRAIGHT[:4], np.array([12.0, 0.3]), CFG) == 0.0  # within miss
    assert anchor_turn(STRAIGHT, STRAIGHT[:4], np.array([20.0, -8.0]), CFG) == 0.0  # too far
    assert anchor_turn(STRAIGHT, STRAIGHT[:4], np.array([3.0, -1.0]), CFG) == 0.0  # too near
    assert anchor_turn(STRAIGHT, STRAIGHT[:4], np.array([-6.0, -6.0]), CFG) == 0.0  # behind
    off = DrivingConfig(anchor_reach=0.0)  # never
    assert anchor_turn(STRAIGHT, STRAIGHT[:4], np.array([8.0, -4.0]), off) == 0.0


def test_the_turn_puts_the_plan_through_the_target():
    target = np.array([8.0, -3.0])  # 3 m right of a straight plan, 8.5 m away
    turn = anchor_turn(STRAIGHT, STRAIGHT[:4], target, CFG)
    assert turn == pytest.approx(math.atan2(-3.0, 8.0))  # the bearing: a miss > 2 anchor_miss
    turned = rotate(STRAIGHT, turn)
    assert crossing(turned, float(np.hypot(*target))) == pytest.approx(target, abs=1e-9)
    assert turned[:, 2] == pytest.approx(STRAIGHT[:, 2])  # heights kept
    # between anchor_miss and twice it, a share of the bearing; the cap bounds it
    small = anchor_turn(STRAIGHT, STRAIGHT[:4], np.array([10.0, 1.1]), CFG)
    assert 0 < small < math.atan2(1.1, 10.0)
    capped = DrivingConfig(anchor_reach=15.0, anchor_max_turn=0.1)
    assert anchor_turn(STRAIGHT, STRAIGHT[:4], target, capped) == pytest.approx(-0.1)


def test_reshape_turns_waypoints_and_path_alike():
    target = np.array([6.0, 6.0, 0.5])
    reshape = route_anchor(target, CFG)
    wp, path = reshape(STRAIGHT[:4].copy(), STRAIGHT.copy())
    assert anchor_turn(STRAIGHT, STRAIGHT[:4], target, CFG) == pytest.approx(
        CFG.anchor_max_turn
    )  # 45° left, capped
    assert path == pytest.approx(rotate(STRAIGHT, CFG.anchor_max_turn))
    assert wp == pytest.approx(path[:4])
    same = reshape(STRAIGHT[:4], None)
    assert same[1] is None
