import gymnasium as gym
import numpy as np
import pytest

import nmr_env  # noqa: F401
from expert.autopilot import Autopilot
from nmr_env.scoring import PENALTIES, Infraction, RouteScore, suite_summary


def _quiet_env(**kwargs):
    return gym.make(
        "NMR-Graded-v0", cameras=None, town_seed=3, num_walkers=0, num_jaywalkers=0, **kwargs
    )


def _env_with_a_car_stopped_ahead():
    """A quiet env, reset, whose one vehicle stands for good 15 m ahead in the ego's lane."""
    env = _quiet_env(traffic_density=0.3)
    env.reset(seed=0)
    u = env.unwrapped
    assert len(u.traffic.vehicles) >= 1
    u.traffic.vehicles = u.traffic.vehicles[:1]
    victim = u.traffic.vehicles[0]
    lane, s, _ = u._ego_lane
    victim.lane, victim.s, victim.plan, victim.lateral = lane, s + 15.0, [], 0.0
    victim.frozen_until = 1e9
    return env, victim


def _blind_drive(env, driver, steps: int, until_hit: bool = False) -> tuple[list[str], dict]:
    """Infraction kinds of ``steps`` steps of ``driver`` (to the first with ``until_hit``)."""
    kinds = []
    for _ in range(steps):
        *_, info = env.step(driver(env.unwrapped.snapshot()))
        kinds += [i["kind"] for i in info["infractions"]]
        if until_hit and kinds:
            break
    return kinds, info


def _constant(action: list[float]):
    """A driver that applies ``action`` whatever it sees."""
    return lambda _snapshot: np.array(action, np.float32)


def test_scripted_collision_costs_0_60(blind_driver):
    env, victim = _env_with_a_car_stopped_ahead()
    try:
        kinds, info = _blind_drive(env, blind_driver, 150)
        assert kinds == ["collision_vehicle"]
        assert info["score"]["infraction_penalty"] == pytest.approx(0.60)
    finally:
        env.close()


class _AlwaysRed:
    def __init__(self, n):
        self.n = n

    def states(self, time):
        return np.full(self.n, 2), np.full(self.n, 99.0)


def test_running_a_red_light_costs_0_70(blind_driver):
    env = _quiet_env(traffic_density=0.0)
    try:
        env.reset(seed=0)
        u = env.unwrapped
        u.signals = _AlwaysRed(len(u.town.approaches))
        kinds = []
        for _ in range(400):
            *_, info = env.step(blind_driver(u.snapshot()))
            kinds += [i["kind"] for i in info["infractions"]]
            if kinds:
                break
        assert kinds == ["red_light"]
        assert info["score"]["infraction_penalty"] == pytest.approx(0.70)
    finally:
        env.close()


def test_route_score_arithmetic():
    score = RouteScore(route_length=200.0, progress=100.0)
    score.infractions += [
        Infraction("collision_vehicle", 1, (0, 0, 0), 1.0),
        Infraction("red_light", 2, (0, 0, 0), 2.0),
    ]
    score.off_road_distance = 20.0
    assert score.route_completion == pytest.approx(50.0)
    assert score.infraction_penalty == pytest.approx(0.6 * 0.7 * 0.9)
    assert score.driving_score == pytest.approx(50.0 * 0.6 * 0.7 * 0.9)
    perfect = RouteScore(route_length=100.0, completed=True)
    summary = suite_summary([score, perfect])
    assert summary["driving_score"] == pytest.approx((score.driving_score + 100.0) / 2)
    assert summary["route_completion"] == pytest.approx(75.0)
    assert set(PENALTIES) == {
        "collision_pedestrian",
        "collision_vehicle",
        "collision_static",
        "red_light",
    }


def test_expert_completes_a_quiet_route():
    env = _quiet_env(traffic_density=0.0)
    try:
        env.reset(seed=1)
        driver = Autopilot()
        for _ in range(3000):
            _, _, terminated, truncated, info = env.step(driver.control(env.unwrapped.snapshot()))
            if terminated or truncated:
                break
        assert info["end_reason"] == "completed"
        assert info["score"]["route_completion"] == 100.0
        assert info["score"]["infractions"]["red_light"] == 0
    finally:
        env.close()


def test_a_car_against_a_body_backs_off_it_but_cannot_push_in(blind_driver):
    env, victim = _env_with_a_car_stopped_ahead()
    try:
        u = env.unwrapped
        kinds, info = _blind_drive(env, blind_driver, 150, until_hit=True)
        assert kinds == ["collision_vehicle"]
        victim.frozen_until = 1e9  # (the crash froze it for 5 s only)
        here = np.array([u.ego.x, u.ego.y])  # the step into it undone: just short of it
        # 3 s of full throttle (18 m when free): it closes the gap only
        kinds += _blind_drive(env, _constant([0.0, 1.0, 0.0]), 30)[0]
        assert np.linalg.norm(here - [u.ego.x, u.ego.y]) < 0.5 and u.ego.speed == 0.0
        here = np.array([u.ego.x, u.ego.y])
        kinds += _blind_drive(env, _constant([0.0, -1.0, 0.0]), 10)[0]  # out, backwards
        back = here - np.array([u.ego.x, u.ego.y])
        assert u.ego.speed < -1.0
        assert np.dot(back, [np.cos(u.ego.yaw), np.sin(u.ego.yaw)]) > 1.0
        assert not u.scene.ego_contact_depths()
        # stop, and into it again at the same place: the same collision
        kinds += _blind_drive(env, _constant([0.0, 0.0, 1.0]), 20)[0]
        kinds += _blind_drive(env, _constant([0.0, 0.5, 0.0]), 60)[0]
        assert np.linalg.norm(here - [u.ego.x, u.ego.y]) < 0.5 and kinds == ["collision_vehicle"]
    finally:
        env.close()
