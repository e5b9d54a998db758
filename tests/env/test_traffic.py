import numpy as np
import pytest

from nmr_env.pedestrians import YIELD_LOOKAHEAD, YIELD_MARGIN, YIELD_PATIENCE, Crowd, EgoBody
from nmr_env.town import LANE_WIDTH, generate_town
from nmr_env.traffic import STOP_LINE_MARGIN, TRAFFIC_IDM, Traffic, traffic_acceleration

IDM_GAP = TRAFFIC_IDM.gap


@pytest.fixture(scope="module")
def town():
    return generate_town(3)


def _single_vehicle(town, lane_key, s):
    traffic = Traffic(town, np.random.default_rng(0), 0.3, (np.zeros(2), 0.0), first_id=0)
    traffic.vehicles = traffic.vehicles[:1]
    v = traffic.vehicles[0]
    v.lane, v.s, v.plan, v.speed, v.lateral = lane_key, s, [], 8.0, 0.0
    v.next_decision = 1e9  # no lane changes in these tests
    traffic._extend_plan(v)
    return traffic, v


def test_vehicle_stops_at_red_light(town):
    ap = town.approaches[0]
    key = ap.lane_keys[0]
    length = town.lane(key).length
    traffic, v = _single_vehicle(town, key, max(5.0, length - 45.0))
    red = np.full(len(town.approaches), 2)
    for k in range(300):
        traffic.step(0.1, 0.1 * k, red, np.zeros((0, 2)))
    assert v.lane == key and v.speed < 0.05
    front = v.s + v.length / 2
    assert length - STOP_LINE_MARGIN - IDM_GAP - 1.0 < front <= length - STOP_LINE_MARGIN + 0.1


def test_vehicle_stops_for_pedestrian_in_path(town):
    key = town.roads[0].forward[0]
    lane = town.lane(key)
    traffic, v = _single_vehicle(town, key, 5.0)
    ped = lane.position(40.0, 0.0)[None, :]
    green = np.zeros(len(town.approaches), int)
    for k in range(200):
        traffic.step(0.1, 0.1 * k, green, ped)
    assert v.speed < 0.05
    assert 40.0 - v.s > v.length / 2  # stopped short of the pedestrian


def test_vehicle_stops_for_ego_body_across_its_lane(town):
    """An ego standing off every lane, across a vehicle's path, stops it short; one parked
    alongside in the neighbouring lane's place (a lane width to the side) does not."""
    key = town.roads[0].forward[0]
    lane = town.lane(key)
    green = np.zeros(len(town.approaches), int)
    for lateral, turn, stops in ((0.8, 1.2, True), (LANE_WIDTH, 0.0, False)):
        traffic, v = _single_vehicle(town, key, 5.0)
        v.speed = 6.0
        xy, yaw = lane.pose(np.array(35.0))
        body = EgoBody(xy + lateral * np.array([-np.sin(yaw), np.cos(yaw)]), float(yaw) + turn,
                       4.6, 1.9)  # fmt: skip
        for k in range(120):
            traffic.step(0.1, 0.1 * k, green, np.zeros((0, 2)), None, None, body)
        assert (v.speed < 0.05) == stops, lateral
        if stops:
            # stopped short: its front bumper before the body's nearest corner
            assert v.s + v.length / 2 < 35.0 - 0.5


def test_idm_free_road_and_standstill():
    assert traffic_acceleration(0.0, 10.0, np.inf, 0.0) == pytest.approx(2.0)
    assert traffic_acceleration(10.0, 10.0, np.inf, 0.0) == pytest.approx(0.0)
    assert traffic_acceleration(5.0, 10.0, 3.0, 0.0) < -3.0  # closing fast on a stopped leader


def _crossing_walker(town):
    """A crowd of one jaywalker already crossing road 0 at its middle, and the crossing's line."""
    road = town.roads[0]
    line = road.centreline
    s = float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()) / 2
    crowd = Crowd(town, np.random.default_rng(0), 0, [(road.road_id, s)], first_id=100)
    walker = crowd.people[0]
    walker.crossing = True
    return crowd, walker


def test_walker_waits_for_a_standing_ego_then_turns_back(town):
    crowd, walker = _crossing_walker(town)
    a, b = walker.path
    across = (b - a) / np.linalg.norm(b - a)
    # the ego stands across the walker's line, its side 2 m ahead of the walker
    ego = EgoBody(a + across * (2.0 + 1.0), float(np.arctan2(across[0], -across[1])), 4.5, 2.0)
    dt, waited = 0.1, 0.0
    for k in range(int((YIELD_PATIENCE + 3.0) / dt)):
        crowd.step(dt, 0.1 * k, ego)
        assert not ego.contains(walker.position(), 0.0)
        waited += dt * (walker.yielding > 0)
        if walker.direction < 0:
            break
    assert walker.direction < 0  # it gave up and walks back to its kerb
    assert waited == pytest.approx(YIELD_PATIENCE, abs=0.15)
    gap = np.linalg.norm(walker.position() - a)
    assert 2.0 - YIELD_MARGIN - walker.walk_speed * YIELD_LOOKAHEAD - 0.5 < gap < 2.0


def test_walker_crosses_when_the_ego_is_elsewhere(town):
    crowd, walker = _crossing_walker(town)
    ego = EgoBody(walker.path[0] + 30.0, 0.0, 4.5, 2.0)
    for k in range(200):
        crowd.step(0.1, 0.1 * k, ego)
        assert walker.yielding == 0.0
    assert not walker.crossing and walker.s == pytest.approx(walker.length)
