"""The expert meets every scenario kind and passes it; it ignores event actors it cannot see."""

import gymnasium as gym
import numpy as np
import pytest

import nmr_env  # noqa: F401
from expert.autopilot import Autopilot
from expert.sight_gate import EventSight
from nmr_env.event_kinds import EVENT_KINDS


def _first_outcome(kind: str, seed: int) -> list:
    """Drive a hard route with only ``kind`` events until the first one is over."""
    env = gym.make("NMR-Hard-v0", cameras=None, event_kinds=(kind,), route_length=400.0)
    obs, _ = env.reset(seed=seed, options={"town_seed": 910 + seed})
    u, agent = env.unwrapped, Autopilot()
    done = False
    while not done:
        obs, _, term, trunc, _ = env.step(agent.act(obs, u.snapshot()))
        over = [e for e in u.events.events if e.state in ("passed", "failed")]
        done = term or trunc or bool(over)
    env.close()
    return over


@pytest.mark.slow
@pytest.mark.parametrize("kind", EVENT_KINDS)
def test_expert_passes_each_event_kind(kind):
    met = []
    for seed in range(6):  # hard routes with only this kind, until one is met
        met = _first_outcome(kind, seed)
        if met:
            break
    assert met, f"no {kind} event was met"
    assert all(e.state == "passed" for e in met), [(e.state, e.reason) for e in met]


def test_sight_gate_hides_unseen_event_actors_and_remembers_seen_ones(monkeypatch):
    env = gym.make("NMR-Hard-v0", cameras=None, event_kinds=("cut_in",))
    obs, _ = env.reset(seed=2, options={"town_seed": 902})
    u, agent = env.unwrapped, Autopilot()
    while not any(e.state == "active" for e in u.events.events):
        obs, *_ = env.step(agent.act(obs, u.snapshot()))
    snap = u.snapshot()
    actor = snap.events[0].actor_id
    gate = EventSight()
    monkeypatch.setattr("expert.sight_gate.visible", lambda s, a: False)
    assert actor not in {a.actor_id for a in gate.filter(snap).actors}
    monkeypatch.setattr("expert.sight_gate.visible", lambda s, a: True)
    assert actor in {a.actor_id for a in gate.filter(snap).actors}
    monkeypatch.setattr("expert.sight_gate.visible", lambda s, a: False)
    assert actor in {a.actor_id for a in gate.filter(snap).actors}  # seen once: known
    background = [a for a in snap.actors if a.kind == "vehicle" and a.actor_id != actor]
    assert len(gate.filter(snap).actors) == len(snap.actors) and background
    env.close()


def test_parked_car_behind_a_building_is_not_visible():
    """A real sight line: the eye inside a block of buildings sees no car beyond them."""
    from nmr_env.line_of_sight import visible

    env = gym.make("NMR-Hard-v0", cameras=None)
    env.reset(seed=0, options={"town_seed": 900})
    snap = env.unwrapped.snapshot()
    car = next(a for a in snap.actors if a.kind == "vehicle")
    assert visible(snap, car) == visible(snap, car)  # deterministic
    from dataclasses import replace

    from nmr_env.line_of_sight import eye_position

    eye = eye_position(snap)
    # a car just behind the nearest building, on the line from the ego's eye through its centre
    b = min(snap.town.buildings, key=lambda b: np.linalg.norm(np.asarray(b.centre) - eye[:2]))
    d = np.asarray(b.centre) - eye[:2]
    spot = np.asarray(b.centre) + (max(b.size[:2]) / 2 + 6.0) * d / np.linalg.norm(d)
    hidden = replace(car, position=np.array([*spot, float(snap.terrain.height(*spot))]))
    assert b.size[2] > 3.0 and not visible(snap, hidden)
    # the same car in the open, beside the ego, is seen
    beside = eye[:2] + 8.0 * np.array([np.cos(snap.ego.yaw), np.sin(snap.ego.yaw)])
    shown = replace(car, position=np.array([*beside, float(snap.terrain.height(*beside))]))
    assert visible(snap, shown)
    env.close()
