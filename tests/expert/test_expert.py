import gymnasium as gym
import numpy as np
import pytest

import nmr_env  # noqa: F401
from expert.autopilot import Autopilot
from expert.controllers import SpeedController, curve_speed_limit, pure_pursuit_steer
from expert.hazards import light_hazard
from nmr_env.dynamics import VehicleParams, longitudinal_accel


def _quiet_env(**kwargs):
    kw = dict(cameras=None, town_seed=3, num_walkers=0, num_jaywalkers=0, traffic_density=0.0)
    kw.update(kwargs)
    return gym.make("NMR-Graded-v0", **kw)


@pytest.mark.parametrize(
    "speed, accel, pitch", [(5.0, 1.0, 0.1), (8.0, -2.0, -0.1), (3.0, 0.0, 0.05)]
)
def test_speed_controller_inverts_the_longitudinal_model(speed, accel, pitch):
    params = VehicleParams()
    throttle, brake = SpeedController(params, 0.1).command(speed, accel, pitch)
    assert longitudinal_accel(params, speed, throttle, brake, pitch) == pytest.approx(
        accel, abs=1e-9
    )


def test_pure_pursuit_signs():
    params = VehicleParams()
    assert pure_pursuit_steer(params, 10.0, 0.0) == 0.0
    assert pure_pursuit_steer(params, 10.0, 2.0) > 0.0  # aim to the left: steer left (+)
    assert pure_pursuit_steer(params, 10.0, -2.0) < 0.0


@pytest.mark.parametrize("radius, straight", [(8.0, 0.0), (8.0, 10.0), (25.0, 4.0)])
def test_curve_speed_on_an_arc_after_a_straight_is_the_comfortable_speed_braked_back(
    radius, straight
):
    # a straight of `straight` m, then a 90° arc of `radius` m, points 1 m apart
    s = np.arange(0.0, straight + radius * np.pi / 2 + 1e-9, 1.0)
    on_arc = np.maximum(s - straight, 0.0) / radius
    x = np.where(s <= straight, s, straight + radius * np.sin(on_arc))
    y = np.where(s <= straight, 0.0, -radius * (1 - np.cos(on_arc)))  # a right turn
    pts = np.stack([x, y], 1)
    v = curve_speed_limit(pts, s, lateral_accel=2.0, decel=2.0)
    # √(a R) braked back at b from the arc's start; the three-point smoothing reaches the full
    # curvature 1/R within 2 m of it
    assert np.sqrt(2.0 * radius + 2 * 2.0 * straight) <= v
    assert v <= np.sqrt(2.0 * radius + 2 * 2.0 * (straight + 2.0)) + 1e-9
    assert curve_speed_limit(np.stack([s, 0 * s], 1), s) > 100  # a straight: no limit
    assert curve_speed_limit(pts[:2], s[:2]) == np.inf


def test_expert_drives_a_short_graded_route_without_infractions():
    env = gym.make("NMR-Graded-v0", cameras=None, town_seed=901, route_length=120.0)
    try:
        env.reset(seed=4)
        expert = Autopilot()
        for _ in range(2000):
            *_, terminated, truncated, info = env.step(expert.control(env.unwrapped.snapshot()))
            if terminated or truncated:
                break
        assert info["end_reason"] == "completed"
        assert sum(info["score"]["infractions"].values()) == 0
        assert info["score"]["driving_score"] == 100.0
    finally:
        env.close()


class _RedUntil:
    def __init__(self, n, t_green):
        self.n, self.t_green = n, t_green

    def states(self, time):
        if time < self.t_green:
            return np.full(self.n, 2), np.full(self.n, self.t_green - time)
        return np.zeros(self.n, int), np.full(self.n, 99.0)


def test_expert_stops_for_red_and_goes_on_green():
    env = _quiet_env()
    try:
        env.reset(seed=0)
        u = env.unwrapped
        u.signals = _RedUntil(len(u.town.approaches), 30.0)
        expert = Autopilot()
        kinds, gap_at_green, causes = [], None, set()
        for _ in range(1200):
            snap = u.snapshot()
            action = expert.control(snap)
            if gap_at_green is None and snap.time >= 29.0:
                hazard = light_hazard(snap, snap.ego.speed)
                assert hazard is not None and hazard.kind == "red_light"
                gap_at_green = hazard.distance
                assert snap.ego.speed < 0.1  # waiting at the line
            if 20.0 <= snap.time < 29.0:  # standing at the red: a decision to stay stopped
                causes.add(expert.brake_cause)
            if snap.time >= 35.0:  # green, moving off: no brake decision
                causes.add("after:" + expert.brake_cause)
            *_, terminated, truncated, info = env.step(action)
            kinds += [i["kind"] for i in info["infractions"]]
            if terminated or truncated:
                break
        assert 0.0 <= gap_at_green < 4.0  # stopped close before the stop line, not past it
        assert causes & {"red_light", ""} == {"red_light"} and "after:red_light" not in causes
        assert "red_light" not in kinds
        assert info["end_reason"] == "completed"
    finally:
        env.close()


def test_expert_brakes_for_a_jaywalker_in_its_path():
    env = _quiet_env(num_jaywalkers=1)
    try:
        env.reset(seed=0)
        u = env.unwrapped
        route = u.route
        i = int(np.searchsorted(route.s, 30.0))
        d = route.points[i + 1] - route.points[i]
        normal = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        p = u.crowd.people[0]
        p.path = np.stack([route.points[i] + 6.0 * normal, route.points[i] - 8.0 * normal])
        p.__post_init__()
        p.s, p.direction, p.walk_speed, p.crossing, p.armed = 0.0, 1.0, 1.0, True, False
        p.wait_until = np.inf
        expert = Autopilot()
        braked, kinds, closest = False, [], np.inf
        for _ in range(400):
            snap = u.snapshot()
            action = expert.control(snap)
            ped = next(a for a in snap.actors if a.kind == "pedestrian")
            closest = min(closest, float(np.linalg.norm(ped.position[:2] - snap.ego.position[:2])))
            hazard = expert.last_hazard
            braked |= bool(action[2] > 0.2 and hazard is not None and hazard.kind == "pedestrian")
            *_, terminated, truncated, info = env.step(action)
            kinds += [i["kind"] for i in info["infractions"]]
            if terminated or truncated:
                break
        assert braked
        assert "collision_pedestrian" not in kinds
        assert closest > 2.5
        assert info["route_progress"] > 40.0  # it went on once the pedestrian had crossed
    finally:
        env.close()


@pytest.mark.slow
def test_the_corridor_box_prefilter_drops_no_hazard():
    from expert.hazards import HORIZON, RouteWindow, _actor_hazard, actor_hazards

    env = gym.make("NMR-Graded-v0", cameras=None, town_seed=3, traffic_density=12.0)
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    expert, found = Autopilot(u.config.vehicle, u.config.policy_dt), 0
    for _ in range(200):
        snap = u.snapshot()
        window = RouteWindow(snap)
        every = [
            h
            for a in snap.actors
            if a.kind != "static"
            and np.linalg.norm(a.position[:2] - snap.ego.position[:2]) <= HORIZON + 10.0
            and (h := _actor_hazard(a, window, snap.ego.size[1] / 2, snap.ego.speed)) is not None
        ]
        assert actor_hazards(snap, window) == every
        found += len(every)
        obs, _, term, trunc, _ = env.step(expert.act(obs, snap))
        if term or trunc:
            break
    assert found > 0  # the drive met hazards to compare
    env.close()
