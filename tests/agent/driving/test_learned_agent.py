import numpy as np
import pytest

from nmr_agent.driving.config import DrivingConfig
from nmr_agent.driving.controller import PID, WaypointController
from nmr_agent.driving.rules import (
    ActorCaution,
    BackOff,
    Creep,
    HeadReading,
    StopRules,
    path_hazard,
)
from nmr_env.dynamics import EgoState, VehicleParams, longitudinal_accel, step_ego

CFG = DrivingConfig()
FRONT = CFG.front


class _Driven:
    """A controller driven with the agent's creep rule, as :class:`LearnedAgent` composes them."""

    def __init__(self, dt=0.1):
        self.controller, self.creep = WaypointController(dt), Creep(CFG, dt)
        self.terms = None

    def reset(self):
        self.controller.reset()
        self.creep.reset()

    def control(self, waypoints, speed, hazard="", **kw):
        hazard, creeping = self.creep.update(hazard, speed)
        action, self.terms = self.controller.control(
            waypoints, speed, hazard, creeping=creeping, **kw
        )
        return action


def _hazard(arc, light, classes, speed):
    return path_hazard(arc, light, classes, speed, CFG)


def _straight(speed, lateral=0.0):
    t = np.arange(1, 5) * 0.5
    return np.stack([speed * t, np.full(4, lateral) * t / 2, np.zeros(4)], -1)


def test_straight_waypoints_give_zero_steer():
    c = _Driven()
    assert c.control(_straight(5.0), 5.0)[0] == pytest.approx(0.0)


def test_waypoints_to_the_left_steer_left():
    c = _Driven()
    assert c.control(_straight(5.0, 2.0), 5.0)[0] > 0.05
    c.reset()
    assert c.control(_straight(5.0, -2.0), 5.0)[0] < -0.05


def test_target_speed_from_waypoint_spacing_is_reached():
    params, dt = VehicleParams(), 0.1
    c = _Driven(dt)
    v = 0.0
    for _ in range(300):
        _, throttle, brake = c.control(_straight(6.0), v)
        v = max(0.0, v + longitudinal_accel(params, v, throttle, brake, 0.0) * dt)
    assert v == pytest.approx(6.0, abs=0.3)


def test_hazard_brakes_and_stopped_waypoints_hold():
    c = _Driven()
    assert c.control(_straight(6.0), 6.0, hazard="red_light")[2] == 1.0
    assert c.control(_straight(0.05), 0.0)[2] == 1.0


def test_creep_after_being_stuck_behind_nothing():
    c = _Driven()
    actions = [c.control(_straight(0.05), 0.0) for _ in range(200)]
    assert any(a[1] > 0 for a in actions)  # it creeps eventually
    assert not any(a[1] > 0 for a in actions[: int(CFG.creep_after / 0.1) - 1])  # not before
    c.reset()
    held = [c.control(_straight(0.05), 0.0, hazard="obstacle") for _ in range(800)]
    assert all(a[1] == 0 for a in held)  # never into a flagged obstacle


def test_back_off_after_pushing_at_standstill_then_drive_again():
    from nmr_env.agent import ControlTerms

    cfg = DrivingConfig(reverse_after=1.0, reverse_duration=2.0, reverse_straight=1.0)
    rule, terms = BackOff(cfg, 0.1), ControlTerms(mode="drive")
    push, ahead = np.array([0.4, 1.0, 0.0], np.float32), np.array([10.0, 0.0, 0.0])
    right = np.array([10.0, -10.0 * np.tan(0.25), 0.0])  # bearing -0.25 rad: half of reverse_turn
    out = [rule.update(push, terms, 0.0, right) for _ in range(10)]
    assert all(a is push for a, _ in out)  # 1 s of pushing before it reacts
    back = [rule.update(push, terms, v, right) for v in (0.0, -0.5, -1.5, -2.0)]
    assert [float(a[1]) for a, _ in back] == [-1.0, -1.0, -0.0, -0.0]  # towards -1.5 m/s
    back += [rule.update(push, terms, -1.0, right) for _ in range(16)]
    assert all(t.mode == "reverse" for _, t in back)
    assert all(a[0] == 0.0 for a, _ in back[:10])  # 1 s straight out of the contact
    # then the nose swings right, towards the target: backwards, that is steering left
    assert all(a[0] == pytest.approx(0.5) and a[1] == pytest.approx(-0.5) for a, _ in back[10:])
    assert rule.update(push, terms, -1.0, right)[0] is push  # 2 s: the controller's again
    weak = np.array([0.4, 0.5, 0.0], np.float32)  # a throttle that may hold on a grade
    assert all(rule.update(weak, terms, 0.0, ahead)[0] is weak for _ in range(100))
    never = BackOff(DrivingConfig(reverse_after=0.0), 0.1)  # 0: off
    assert all(never.update(push, terms, 0.0, ahead)[0] is push for _ in range(100))


def test_a_red_held_past_any_real_red_phase_is_overridden_by_a_creep():
    c = _Driven()
    n = int(CFG.red_patience / 0.1)
    actions = [c.control(_straight(0.05), 0.0, hazard="red_light") for _ in range(n + 10)]
    assert all(a[1] == 0 and a[2] == 1.0 for a in actions[: n - 1])
    assert any(a[1] > 0 for a in actions[n:]) and c.creep.through_red


def test_target_speed_follows_the_plan_accelerating_from_a_stop():
    t = np.arange(1, 5) * 0.5
    accelerating = np.stack([t**2, np.zeros(4), np.zeros(4)], -1)  # 2 m/s² from rest
    _, terms = WaypointController(0.1).control(accelerating, 0.0)
    assert terms.target_speed == pytest.approx(3.0)  # speed over the last second


def test_pid_integrates_and_takes_dt():
    pid = PID(1.0, 1.0, 0.0, 0.1)
    out = [pid(1.0) for _ in range(10)]
    assert out[-1] > out[0] > 1.0
    with pytest.raises(ValueError, match="dt"):
        PID(1, 0, 0, 0.0)


def _checks(classes_of, speed=0.0, waypoints=None):
    """Path checks of a straight plan, with classes given per point by ``classes_of``."""
    from nmr_agent.driving.queries import path_checks

    wp = _straight(speed) if waypoints is None else waypoints
    c = path_checks(wp, speed, 4)
    return c["arc"], c["light"], classes_of(c)


def test_path_checks_flag_a_red_zone_within_stopping_range_unless_green_outvotes_it():
    from nmr_env.labels import GREEN_LIGHT, RED_LIGHT, ROAD

    def zone(lo, hi, cls=RED_LIGHT):
        return lambda c: np.where(c["light"] & (c["arc"] >= lo) & (c["arc"] <= hi), cls, ROAD)

    # the ego stands in the stop zone (from 1 m to its line 4 m ahead of the contact point)
    kind, dist = _hazard(*_checks(zone(1.0, 4.0)), 0.0)
    assert kind == "red_light" and dist == pytest.approx(4.0 - FRONT)
    # a zone 14-18 m ahead: out of reach at rest, in reach at 9 m/s, its line at 18 m
    assert _hazard(*_checks(zone(14.0, 18.0)), 0.0) == ("", None)
    kind, dist = _hazard(*_checks(zone(14.0, 18.0), 9.0), 9.0)
    assert kind == "red_light" and dist == pytest.approx(18.0 - FRONT)
    green = lambda c: np.where(c["light"] & (c["arc"] <= 4.0),  # noqa: E731
                               np.where(c["arc"] <= 1.0, RED_LIGHT, GREEN_LIGHT), ROAD)  # fmt: skip
    assert _hazard(*_checks(green), 0.0) == ("", None)


def test_obstacles_count_at_the_plans_arrival_times_ahead_of_the_bumper():
    from nmr_env.labels import OBSTACLE, ROAD

    def box(lo, hi, t=None):
        def classes(c):
            at = ~c["light"] & (c["arc"] >= lo) & (c["arc"] <= hi)
            if t is not None:
                at &= c["t"] == t
            return np.where(at, OBSTACLE, ROAD)

        return classes

    assert _hazard(*_checks(box(0.0, FRONT - 0.1)), 0.0) == ("", None)  # own body
    kind, dist = _hazard(*_checks(box(8.0, 9.0)), 0.0)
    assert kind == "obstacle" and dist == pytest.approx(8.0 - FRONT)
    arc, light, classes = _checks(box(0.0, 30.0, t=2), 6.0)  # only where the ego is at t = 1 s
    kind, dist = _hazard(arc, light, classes, 6.0)
    assert kind == "obstacle" and 4.5 <= dist + FRONT <= 7.5


def test_path_checks_follow_a_curving_plan_across_the_body():
    from nmr_agent.driving.queries import path_checks, stopping_reach

    OBSTACLE_ACROSS = CFG.obstacle_across

    t = np.arange(1, 5) * 0.5
    turn = np.stack([6 * np.sin(t / 2) * 4, 24 * (1 - np.cos(t / 2)), np.zeros(4)], -1)
    c = path_checks(turn, 9.0, 4)
    obstacle = ~c["light"]
    pts, arc = c["points"][obstacle], c["arc"][obstacle]
    centre = pts[len(OBSTACLE_ACROSS) // 2 :: len(OBSTACLE_ACROSS)]
    assert centre[-1, 1] > 5.0  # the checked path turns left with the plan
    assert np.all(np.diff(arc[:: len(OBSTACLE_ACROSS)]) > 0)
    assert arc.max() == pytest.approx(stopping_reach(9.0, CFG.obstacle_margin), abs=0.5)
    # without the stop-zone rows (a model with decision heads): the same obstacle rows alone
    bare = path_checks(turn, 9.0, 4, lights=False)
    assert not bare["light"].any() and np.array_equal(bare["points"], c["points"][obstacle])
    assert set(c["t"][obstacle].tolist()) == {0, 1, 2, 3, 4}
    assert c["arc"][c["light"]].max() < arc.max()  # stop zones only within the stopping reach


def test_a_flagged_hazard_is_followed_not_slammed():
    from nmr_env.dynamics import VehicleParams, longitudinal_accel

    params, dt = VehicleParams(), 0.1
    c = _Driven(dt)
    far = c.control(_straight(9.0), 3.0, hazard="obstacle", hazard_distance=25.0)
    assert far[1] > 0.0 and far[2] == 0.0  # slow, with the hazard far ahead: it still drives
    c.reset()
    x, v, gap0 = 0.0, 9.0, 40.0
    for _ in range(300):  # a standing obstacle 40 m ahead of the bumper
        a = c.control(_straight(9.0), v, hazard="obstacle", hazard_distance=gap0 - x)
        assert a[2] < 1.0 or v < 0.5  # never a full brake while rolling
        v = max(0.0, v + longitudinal_accel(params, v, a[1], a[2], 0.0) * dt)
        x += v * dt
    assert v < 0.05 and 1.0 < gap0 - x < 6.0  # stopped short of it, at about the standstill gap


def test_route_target_pulls_a_drifting_plan_back_but_leaves_turns_alone():
    from nmr_agent.driving.controller import route_correction

    plan = _straight(9.0)  # the plan holds the heading; the route's target is 2 m to the left
    assert route_correction(plan, np.array([25.0, 2.0, 0.0])) == pytest.approx(np.arctan2(2, 25))
    assert route_correction(plan, np.array([25.0, -1.0, 0.0])) < 0
    assert route_correction(plan, np.array([16.0, -16.0, 0.0])) == 0.0  # a turn: the plan's call
    unless = CFG.with_changes({"route_max_miss": 20.0})
    assert route_correction(plan, np.array([16.0, -16.0, 0.0]), unless) < -0.5  # unless
    assert route_correction(plan, np.array([5.0, 1.0, 0.0])) == 0.0  # too close to steer by
    assert route_correction(_straight(0.0), np.array([25.0, 2.0, 0.0])) == 0.0  # standing plan
    assert route_correction(plan, None) == 0.0


def _rule(**settings):
    """The learned agents' stop rules alone (no checkpoint) with ``settings`` changed."""
    return StopRules(CFG.with_changes(settings), 0.1)


def _heads(p_light, p_actor=0.0, dist=12.0, state=3):
    """Decision-head readings with p(``state``) of the light head and p(pedestrian)."""
    import torch

    light = torch.zeros(1, 4)
    light[0, 0], light[0, state] = 1 - p_light, p_light
    brake = torch.tensor([[1 - p_actor, 0.0, p_actor, 0.0]])
    return HeadReading.of({"light_logits": light.clamp_min(1e-6).log(),
                           "brake_logits": brake.clamp_min(1e-6).log(),
                           "light_distance": torch.tensor([dist])})  # fmt: skip


def test_a_near_route_target_gives_way_to_the_next_only_when_asked():
    from nmr_agent.driving.learned import route_target

    near = np.array([5.0, -1.0, 0.25], np.float32)
    after = np.array([9.0, -28.0, 0.5], np.float32)
    obs = {"target_point": near, "next_target_point": after}
    assert np.array_equal(route_target(obs), near)  # 0: the env's own switch
    assert np.array_equal(route_target(obs, 8.0), after)  # √26 m < 8 m
    assert np.array_equal(route_target(obs, 5.0), near)  # √26 m ≥ 5 m
    assert np.array_equal(route_target({"target_point": near}, 8.0), near)  # no next: kept
    # a next target farther than the model was trained on (√865 ≈ 29.4 m) is not taken
    assert np.array_equal(route_target(obs, 8.0, next_reach=29.0), near)
    assert np.array_equal(route_target(obs, 8.0, next_reach=30.0), after)
    assert CFG.target_next_reach == 32.0  # the env's 30 m spacing + its 2 m drop


def test_driving_settings_change_the_rule_and_bad_ones_are_named():
    assert _rule().decide(_heads(0.6), "", None, 6.0) == ("red_light", 12.0)
    assert _rule(light_on=0.7).decide(_heads(0.6), "", None, 6.0) == ("", None)
    with pytest.raises(ValueError, match="light_of"):
        CFG.with_changes({"light_of": 0.2})
    with pytest.raises(ValueError, match="light_off"):
        CFG.with_changes({"light_off": 0.6})  # above light_on
    with pytest.raises(ValueError, match="speed_floor"):
        CFG.with_changes({"speed_floor": float("nan")})
    with pytest.raises(ValueError, match="min_hazard_points"):
        CFG.with_changes({"min_hazard_points": "1.5"})
    with pytest.raises(ValueError, match="path_steer"):
        CFG.with_changes({"path_steer": "maybe"})


def test_every_driving_field_is_settable_by_its_text_and_derived_values_follow_their_home():
    import dataclasses

    from expert.controllers import HOLD_SPEED
    from nmr_env.town import CRUISE_SPEED

    for f in dataclasses.fields(DrivingConfig):
        value = getattr(CFG, f.name)
        if isinstance(value, bool):
            text = "false" if value else "true"
        elif isinstance(value, tuple):
            text = ",".join(str(2 * x) for x in value)
        elif isinstance(value, int):
            text = str(value + 1)
        else:  # (a probability near 1 changes downwards)
            text = str((value * 1.5 if value * 1.5 <= 1 else value / 2) if value else 0.1)
        changed = CFG.with_changes({f.name: text})
        assert getattr(changed, f.name) != value and set(changed.changes()) == {f.name}, f.name
    assert FRONT == VehicleParams().size[0] / 2 and CFG.max_speed == CRUISE_SPEED
    assert CFG.hold_speed == HOLD_SPEED and CFG.max_brake_decel == VehicleParams().max_brake_decel


def test_decision_heads_stop_for_the_light_with_hysteresis_and_brake_for_actors():
    ACTOR_OVERRIDE, ACTOR_PATIENCE = CFG.actor_override, CFG.actor_patience
    agent, heads = _rule(), _heads
    v = 6.0  # [m/s]: stopping from 12 m needs 1.5 m/s², well inside COMMIT_DECEL
    assert agent.decide(heads(0.4), "", None, v) == ("", None)  # below LIGHT_ON: no stop
    assert agent.decide(heads(0.6), "", None, v) == ("red_light", 12.0)
    assert agent.decide(heads(0.4), "", None, v) == ("red_light", 12.0)  # held above LIGHT_OFF
    assert agent.decide(heads(0.2), "", None, v) == ("", None)  # released: go
    # a path-check red zone is not a stop any more; a path-check obstacle is kept, nearest first
    assert agent.decide(heads(0.0), "red_light", 3.0, v) == ("", None)
    assert agent.decide(heads(0.6), "obstacle", 5.0, v) == ("obstacle", 5.0)
    assert agent.decide(heads(0.0, 0.7), "", None, v) == ("obstacle", None)  # actor: full brake
    # held at standstill by the actor cause alone: after ACTOR_PATIENCE it is ignored for a
    # while (the controller creeps); a path-check obstacle still stops the car meanwhile
    agent.reset()
    held = [agent.decide(heads(0.0, 0.7), "", None, 0.0) for _ in range(200)]
    patience = round(ACTOR_PATIENCE / 0.1)
    assert all(h == ("obstacle", None) for h in held[:patience])
    assert held[patience + 1] == ("", None)
    assert agent.decide(heads(0.0, 0.7), "obstacle", 2.0, 0.0) == ("obstacle", 2.0)
    free = held[patience + 1 :].index(("obstacle", None))  # then the head brakes again
    assert free == pytest.approx(ACTOR_OVERRIDE / 0.1 - 1, abs=2)


def test_light_stop_commits_to_go_on_a_yellow_inside_the_dilemma_zone():
    import torch

    COMMIT_DECEL, COMMIT_REACTION, COMMIT_RESET = (
        CFG.commit_decel,
        CFG.commit_reaction,
        CFG.commit_reset,
    )
    agent = _rule()

    def heads(state, dist):
        light = torch.full((1, 4), 1e-6)
        light[0, state] = 1.0
        return HeadReading.of({"light_logits": light.log(),
                               "brake_logits": torch.tensor([[0.0, -20, -20, -20]]),
                               "light_distance": torch.tensor([dist])})  # fmt: skip

    v = 9.0
    zone = round(v * COMMIT_REACTION + v * v / (2 * COMMIT_DECEL))  # 14.3 m, rounded: 14
    yellow, red = 2, 3
    # a yellow that turns on at 20 m is a stop; the same at 10 m is a go, held as it turns red
    assert agent.decide(heads(yellow, zone + 6), "", None, v) == ("red_light", zone + 6)
    agent.light.reset()
    assert agent.decide(heads(yellow, zone - 4), "", None, v) == ("", None)
    assert agent.decide(heads(red, zone - 8), "", None, v) == ("", None)
    # past the line the next light, red far ahead, is a stop again
    far = zone - 8 + COMMIT_RESET + 20
    assert agent.decide(heads(red, far), "", None, v) == ("red_light", far)
    # a red that turns on inside the zone is still a stop (braking beats running it)
    agent.light.reset()
    assert agent.decide(heads(red, zone - 4), "", None, v) == ("red_light", zone - 4)


def test_pure_pursuit_on_a_circular_path_steers_for_its_curvature():
    from expert.controllers import lookahead_distance
    from nmr_agent.driving.config import VEHICLE
    from nmr_agent.driving.controller import path_aim

    radius = 15.0
    theta = np.arange(1, 11) / radius  # points 1..10 m along a left circle tangent at the ego
    path = np.stack([radius * np.sin(theta), radius * (1 - np.cos(theta)), 0 * theta], 1)
    assert lookahead_distance(3.0) == 4.0  # the expert's minimum look-ahead: path point 4
    np.testing.assert_allclose(path_aim(path, 3.0), path[3, :2])
    np.testing.assert_allclose(path_aim(path, 50.0), path[-1, :2])  # capped at the path's end
    mid = path_aim(path, 5.0)  # 4.5 m: halfway along the chord between points 4 and 5
    np.testing.assert_allclose(mid, path[3:5, :2].mean(0))
    ctl = WaypointController(dt=0.1)
    wp = np.array([[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0]])  # straight: ignored
    steer = ctl.control(wp, 3.0, path=path)[0][0]
    expected = np.arctan(VEHICLE.wheelbase / radius) / VEHICLE.max_steer  # on the circle: exact
    assert steer == pytest.approx(expected, rel=1e-5)
    assert ctl.control(wp, 3.0)[0][0] == pytest.approx(0.0, abs=1e-6)  # no path: the waypoints


class _Incline:
    """A plane rising at ``grade`` along +x (the gradient :func:`step_ego` reads)."""

    def __init__(self, grade: float) -> None:
        self.grade = grade

    def gradient(self, x: float, y: float) -> tuple[float, float]:
        return self.grade, 0.0


def _climb(cfg: DrivingConfig, grade: float, hazard_at: float | None = None, steps: int = 400):
    """Drive straight up a constant ``grade`` with the env's dynamics; speeds [m/s], gaps [m].

    ``hazard_at``: a standing obstacle this far ahead of the start [m] (bumper to it).
    """
    params, dt = VehicleParams(), 0.1
    ctl = WaypointController(dt, cfg)
    state, speeds, gaps = EgoState(0.0, 0.0, 0.0), [], []
    for _ in range(steps):
        gap = None if hazard_at is None else hazard_at - state.x * np.hypot(1.0, grade)
        kw = {} if gap is None else {"hazard": "obstacle", "hazard_distance": gap}
        steer, throttle, brake = ctl.control(_straight(6.0), state.speed, **kw)[0]
        state = step_ego(state, 0.0, throttle, brake, _Incline(grade), params, dt)
        speeds.append(state.speed)
        gaps.append(gap)
    return np.array(speeds), gaps, ctl


def test_the_slope_observer_sees_the_grade_and_climbs_a_30_percent_street():
    pitch = float(np.arctan(0.30))  # 16.7°: g·sin θ = 2.82 m/s², the engine's limit is 4
    assert CFG.slope_observer and CFG.max_throttle == 1.0  # both the defaults
    speeds, _, ctl = _climb(CFG, 0.30)
    assert speeds.min() > -0.05 and speeds[-50:].mean() == pytest.approx(6.0, abs=0.3)
    resist = 9.81 * np.sin(pitch) + VehicleParams().rolling_coeff * 9.81 * np.cos(pitch)
    drag = VehicleParams().drag_coeff * 36.0 / VehicleParams().mass
    assert ctl.slope.resistance == pytest.approx(resist + drag, abs=0.05)
    # Without it (and with 0.75 of the throttle, the default before) the car crawls: 2.7 m/s
    # after 40 s.
    speeds, _, _ = _climb(CFG.with_changes({"slope_observer": False, "max_throttle": 0.75}), 0.30)
    assert speeds.max() < 3.0


def test_with_the_observer_a_car_behind_a_hazard_on_a_30_percent_street_does_not_roll_back():
    speeds, gaps, _ = _climb(CFG, 0.30, hazard_at=30.0, steps=300)
    assert speeds.min() > -0.1 and speeds[-1] == 0.0 and 1.0 < gaps[-1] < 6.0
    # Without it the car-following law's throttle is below gravity's pull: it rolls back.
    speeds, _, _ = _climb(CFG.with_changes({"slope_observer": False}), 0.30, hazard_at=30.0)
    assert speeds.min() < -5.0


def test_red_hold_gap_holds_a_car_stopped_at_its_line_while_the_predicted_line_drifts():
    # A car stopped 1.6 m before a red (the IDM's standstill gap is 1.5 m) whose predicted line
    # drifts away as the light head's distance does at the line (route 8 of Hills: 1.5 → 3.9 m).
    wp = np.array([[0.5, 0, 0], [1.0, 0, 0], [1.5, 0, 0], [2.0, 0, 0]])
    assert CFG.red_hold_gap == 2.0  # the default
    creeping = CFG.with_changes({"red_hold_gap": 0.0})
    for drift in (1.8, 2.5, 3.4):
        creep = WaypointController(0.1, creeping).control(wp, 0.0, hazard="red_light",
                                                          hazard_distance=drift)[0]  # fmt: skip
        assert creep[1] > 0.0 and creep[2] == 0.0  # without it the car creeps on to the gap
        held = WaypointController(0.1, CFG.with_changes({"red_hold_gap": 2.0}))
        action, terms = held.control(wp, 0.0, hazard="red_light", hazard_distance=drift)
        assert action[1] == 0.0 and action[2] == 1.0 and terms.mode == "hazard_brake"
    # beyond the gap, or moving, or for an obstacle, the IDM still decides
    held = WaypointController(0.1, CFG.with_changes({"red_hold_gap": 2.0}))
    assert held.control(wp, 0.0, hazard="red_light", hazard_distance=6.0)[0][1] > 0.0
    assert held.control(wp, 0.0, hazard="obstacle", hazard_distance=4.0)[0][1] > 0.0
    for speed in (0.5, 2.0):  # a moving car: the creeping stack's action exactly
        kw = {"hazard": "red_light", "hazard_distance": 3.0}
        default = WaypointController(0.1, creeping).control(wp, speed, **kw)[0]
        latched = WaypointController(0.1, CFG.with_changes({"red_hold_gap": 2.0}))
        np.testing.assert_array_equal(latched.control(wp, speed, **kw)[0], default)


def test_the_actor_brake_holds_through_a_dip_of_the_head_only_with_hysteresis():
    v = 4.0  # [m/s]
    dips = [0.6, 0.35, 0.45, 0.2]  # p(brake for an actor) over four steps
    at_half = CFG.with_changes({"actor_on": "0.5", "actor_hysteresis": "0"})
    plain = StopRules(at_half, 0.1)
    assert [plain.decide(_heads(0.0, p), "", None, v)[0] for p in dips] == [
        "obstacle", "", "", ""]  # fmt: skip
    held = StopRules(at_half.with_changes({"actor_hysteresis": "0.2"}), 0.1)
    assert [held.decide(_heads(0.0, p), "", None, v)[0] for p in dips] == [
        "obstacle", "obstacle", "obstacle", ""]  # fmt: skip
    assert held.decide(_heads(0.0, 0.45), "", None, v) == ("", None)  # a new start needs 0.5
    with pytest.raises(ValueError, match="actor_hysteresis"):
        at_half.with_changes({"actor_hysteresis": "0.6"})


def test_caution_caps_the_speed_while_the_actor_cause_is_likely_and_brakes_down_to_it():
    assert ActorCaution(CFG.with_changes({"caution_on": "0"}), 0.1).update(0.2) == np.inf  # never
    cfg = CFG.with_changes({"caution_on": "0.2", "caution_speed": "3.0", "caution_hold": "0.3"})
    caution = ActorCaution(cfg, 0.1)
    # on from 0.2, held 0.3 s after p last reached it (a dip of two steps), then released
    caps = [caution.update(p) for p in (0.1, 0.25, 0.1, 0.1, 0.3, 0.1, 0.1, 0.1, 0.1)]
    assert caps == [np.inf, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, np.inf, np.inf]
    # above the cap the controller brakes with caution_brake, not the gentler overspeed brake
    controller = WaypointController(0.1, cfg)
    action, terms = controller.control(_straight(9.0), 9.0, speed_limit=3.0, limit_brake=1.0)
    assert terms.target_speed == pytest.approx(3.0) and terms.mode == "overspeed"
    assert action[1] == 0.0 and action[2] == pytest.approx(1.0)
    action, _ = controller.control(_straight(9.0), 9.0, speed_limit=3.0)
    assert action[2] == pytest.approx(cfg.overspeed_brake)
    # a cap above the plan's own speed is no cap: no brake from it
    action, terms = controller.control(_straight(2.5), 2.6, speed_limit=3.0, limit_brake=1.0)
    assert terms.mode != "overspeed" and action[2] == 0.0
    with pytest.raises(ValueError, match="caution_on"):
        CFG.with_changes({"caution_on": "0.6"})  # above actor_on (0.25)
