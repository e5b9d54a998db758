"""Scenario events: planning, staging, outcomes, scripts and sight lines."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import nmr_env  # noqa: F401
from nmr_env.config import EnvConfig
from nmr_env.event_kinds import EVENT_KINDS
from nmr_env.event_plan import MIN_SEPARATION, Event, RouteSpan, polyline_crossing
from nmr_env.events import Events, VehicleScript
from nmr_env.line_of_sight import blocked_by_boxes, blocked_by_terrain
from nmr_env.scoring import Infraction
from nmr_env.traffic import TrafficVehicle


def test_polyline_crossing_is_the_closed_form_point():
    a = np.array([[0.0, 0.0], [10.0, 0.0]])
    b = np.array([[3.0, -4.0], [3.0, 6.0]])
    assert polyline_crossing(a, b) == pytest.approx((3.0, 4.0))
    assert polyline_crossing(a, np.array([[0.0, 1.0], [10.0, 1.0]])) is None


def _hard(**kw):
    return gym.make("NMR-Hard-v0", cameras=None, **kw)


def test_hard_env_plans_spaced_events_by_seed():
    env = _hard()
    env.reset(seed=3, options={"town_seed": 903})
    first = [(e.kind, e.s) for e in env.unwrapped.events.events]
    env.reset(seed=3, options={"town_seed": 903})
    again = [(e.kind, e.s) for e in env.unwrapped.events.events]
    env.close()
    assert first == again and len(first) >= 2
    s = [p[1] for p in first]
    assert all(b - a >= MIN_SEPARATION for a, b in zip(s, s[1:], strict=False))
    assert {k for k, _ in first} <= set(EVENT_KINDS)


def test_events_are_drawn_last_so_the_episode_is_otherwise_unchanged():
    """Traffic, walkers and lights of an episode do not move when events are switched on."""
    states = []
    for spacing in (0.0, 150.0):
        env = gym.make("NMR-Hills-v0", cameras=None, event_spacing=spacing)
        env.reset(seed=5, options={"town_seed": 905})
        u = env.unwrapped
        states.append((u.route.points.copy(), u.traffic.poses()[0].copy(), u.crowd.positions()))
        if spacing:
            assert u.events.events
        else:
            assert not u.events.events
        env.close()
    for a, b in zip(*states, strict=True):
        np.testing.assert_array_equal(a, b)


def test_event_options_are_checked():
    with pytest.raises(ValueError, match="event_kinds.*valid kinds"):
        EnvConfig(event_kinds=("meteor",))
    with pytest.raises(ValueError, match="event_spacing"):
        EnvConfig(event_spacing=10.0)
    assert EnvConfig.from_kwargs(event_kinds=["walker"]).event_kinds == ("walker",)


def test_event_outcomes_follow_the_ego():
    span = RouteSpan(("a", "b", 0), 0.0, 100.0, True)
    ev = Events([Event("walker", 50.0, 7, 53.0, {}, span, state="active"),
                 Event("cut_in", 80.0, 8, 100.0, {}, span, state="active"),
                 Event("lead_brake", 90.0, 9, 100.0, {}, span)])  # fmt: skip
    ev.update(53.5, [], None)
    assert [e.state for e in ev.events] == ["passed", "active", "pending"]
    hit = Infraction("collision_vehicle", 8, (0.0, 0.0, 0.0), 1.0)
    ev.update(60.0, [hit], None)
    assert ev.events[1].state == "failed" and ev.events[1].reason == "collision_vehicle"
    ev.update(61.0, [], "blocked")
    assert ev.events[2].state == "not_reached"


def test_lead_script_brakes_at_its_point_then_holds():
    script = VehicleScript("lead_brake", brake_at=(("a", "b", 0), 30.0), decel=6.0)
    v = TrafficVehicle(1, ("a", "b", 0), 29.0, 9.0, 9.0, script=script)
    assert script.acceleration(v, 0.0, 0.5) == 0.5  # not there yet: the IDM's
    v.s = 30.5
    assert script.acceleration(v, 0.1, 0.5) == -6.0
    v.speed = 0.0
    assert script.acceleration(v, 1.0, 0.5) is None  # stands LEAD_HOLD seconds
    assert script.acceleration(v, 10.0, 0.5) == 0.5  # then drives on


def test_sight_lines_are_blocked_by_boxes_and_crests():
    eye = np.array([0.0, 0.0, 1.6])
    targets = np.array([[20.0, 0.0, 1.0], [20.0, 10.0, 1.0]])
    box = (np.array([[10.0, 0.0, 1.0]]), np.array([[1.0, 1.0, 1.0]]), np.array([0.3]))
    assert blocked_by_boxes(eye, targets, *box).tolist() == [True, False]

    class Bump:  # a 2 m ridge across x = 10 m
        def height(self, x, y):
            return 2.0 * np.exp(-((np.asarray(x) - 10.0) ** 2))

    low = np.array([[20.0, 0.0, 0.5]])
    high = np.array([[20.0, 0.0, 3.0]])  # the line passes 2.3 m over the ridge
    assert blocked_by_terrain(eye, low, Bump()).tolist() == [True]
    assert blocked_by_terrain(eye, high, Bump()).tolist() == [False]


def test_event_state_saves_and_restores():
    env = _hard()
    obs, _ = env.reset(seed=1, options={"town_seed": 901})
    u = env.unwrapped
    from expert.autopilot import Autopilot

    agent = Autopilot()
    for _ in range(300):
        obs, *_ = env.step(agent.act(obs, u.snapshot()))
    saved = env.unwrapped.save_state()
    before = [dataclasses.astuple(e)[:2] + (e.state,) for e in u.events.events]
    for _ in range(200):
        obs, *_ = env.step(agent.act(obs, u.snapshot()))
    u.restore_state(saved)
    assert [dataclasses.astuple(e)[:2] + (e.state,) for e in u.events.events] == before
    env.close()
