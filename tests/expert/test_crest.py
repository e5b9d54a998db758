"""The expert's blind-crest rule: it can always stop within the sight distance."""

import gymnasium as gym
import numpy as np

import nmr_env  # noqa: F401  (registers the ids)
from expert.autopilot import Autopilot
from expert.crest import CrestSpeed
from nmr_env.route import Route
from nmr_env.sight import SIGHT_RANGE, sight_distance, stopping_distance
from nmr_env.town import CRUISE_SPEED


class _Profile:
    """A heightfield that varies along world x only: ``h(x) = interp(x, xs, hs)``."""

    def __init__(self, xs: np.ndarray, hs: np.ndarray) -> None:
        self.xs, self.hs = xs, hs

    def height(self, x, y):
        return np.interp(np.asarray(x, float), self.xs, self.hs) + 0.0 * np.asarray(y, float)


def _straight_route(length: float) -> Route:
    s = np.arange(0.0, length + 1.0)
    pts = np.stack([s, np.zeros_like(s)], axis=1)
    return Route((), pts, s, pts[::30], s[::30])


def _descent_beyond(route: Route, h: np.ndarray, at: float, sight: float) -> float:
    grade = np.diff(h) / np.diff(route.s)
    lo, hi = np.searchsorted(route.s, [at, at + sight])
    return float(min(grade[lo : max(hi, lo + 1)].min(), 0.0))


def test_the_limit_keeps_every_stop_within_sight_over_a_blind_crest():
    route = _straight_route(400.0)
    # level, a 12 m vertical curve into a 30 % descent (a tabled junction's edge)
    x = route.s
    grade = np.where(x < 200, 0.0, np.where(x > 212, -0.30, -0.30 * (x - 200) / 12))
    h = np.concatenate([[0.0], np.cumsum(grade[:-1])])
    terrain, rule = _Profile(x, h), CrestSpeed()
    assert rule.limit(route, _Profile(x, 0 * h), 150.0) == np.inf  # the level: no limit
    far = rule.limit(route, terrain, 50.0)
    near = rule.limit(route, terrain, 190.0)
    assert near < far and near < CRUISE_SPEED  # slower than cruising when the crest is near
    for at in np.arange(150.0, 215.0, 1.0):
        v = rule.limit(route, terrain, at)
        sight = sight_distance(route.s, h, at)
        if sight < SIGHT_RANGE:  # else the road is open ahead and no crest limits the speed
            assert stopping_distance(v, _descent_beyond(route, h, at, sight)) <= sight + 1e-6


def test_the_expert_keeps_its_stop_within_sight_on_a_hills_route():
    env = gym.make("NMR-Hills-v0", cameras=None, town_seed=5, num_walkers=0, num_jaywalkers=0,
                   traffic_density=0.0, route_length=300.0)  # fmt: skip
    try:
        env.reset(seed=2)
        u = env.unwrapped
        route, terrain = u.route, u.town.terrain
        h = terrain.height(route.points[:, 0], route.points[:, 1])
        expert = Autopilot()
        expert.reset()
        worst, slowed = -np.inf, 0
        for _ in range(500):
            snap = u.snapshot()
            at, v = snap.route_progress, snap.ego.speed
            sight = sight_distance(route.s, h, at)
            if at < route.length - 60:
                # control lag: the speed loop tracks the limit within one step's braking
                excess = stopping_distance(v, _descent_beyond(route, h, at, sight)) - sight
                worst = max(worst, excess)
                slowed += v < 8.0 and sight < 40.0
            _, _, term, trunc, _ = env.step(expert.control(snap))
            if term or trunc:
                break
        assert worst < 1.0
        assert slowed > 0  # the route has a blind crest it slowed for
    finally:
        env.close()
