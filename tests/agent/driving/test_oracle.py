import gymnasium as gym
import numpy as np
import pytest
import torch

import nmr_env  # noqa: F401
from nmr_agent.driving.oracle import OracleAgent
from nmr_agent.driving.registry import AGENTS, learned_kind, make_agent
from nmr_env import bezier
from nmr_env.labels import OBSTACLE, RED_LIGHT, ROAD, Labeller, present_classes


@pytest.fixture(scope="module")
def scene():
    env = gym.make("NMR-Graded-v0", cameras=None, town_seed=3, traffic_density=12.0)
    obs, _ = env.reset(seed=4)
    for _ in range(40):
        obs, *_ = env.step(np.array([0.0, 0.5, 0.0], np.float32))
    yield env.unwrapped.snapshot()
    env.close()


def test_oracle_names_build_privileged_agents_of_their_kind():
    assert {"nmr-oracle", "nmr-oracle-lights", "planar-oracle-obstacles"} <= set(AGENTS)
    assert "planar-oracle-surface" not in AGENTS  # planar predicts no surface
    assert learned_kind("nmr-oracle-lights") == "nmr" and learned_kind("expert") is None
    agent = make_agent("nmr-oracle-lights")
    assert isinstance(agent, OracleAgent) and agent.privileged and agent.parts == ("lights",)
    with pytest.raises(ValueError, match="oracle parts"):
        OracleAgent("nmr", parts=("radar",))


def test_oracle_replaces_only_its_parts_classes_with_the_truth(scene):
    gx, gy = bezier.cell_centres()
    points = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    truth = present_classes(scene, points)
    assert {ROAD, OBSTACLE} <= set(truth.tolist())
    out = {"check_points": torch.tensor(points)[None]}
    everywhere_red = np.full(len(points), RED_LIGHT)
    for parts in (("lights",), ("obstacles",)):
        agent = OracleAgent("planar", parts=parts)
        got = agent._adjust_plan(
            {**out, "check_classes": torch.from_numpy(everywhere_red)[None]}, scene
        )["check_classes"][0].numpy()
        if parts == ("lights",):  # every light decision is the truth's
            np.testing.assert_array_equal(got, truth)
        else:  # true obstacles appear; the model's (false) red stays where no obstacle is
            np.testing.assert_array_equal(got, np.where(truth == OBSTACLE, OBSTACLE, RED_LIGHT))


def test_oracle_surface_is_the_labels_patch(scene):
    agent = OracleAgent("nmr", parts=("surface",))
    enc = agent._adjust_encoding({"ctrl": torch.zeros(1, 5, 7, 3)}, scene)
    labeller = Labeller()
    _, z = labeller.surface_points(scene)
    expected = labeller.fitter.fit(z.ravel())
    np.testing.assert_allclose(enc["ctrl"][0].numpy(), expected, atol=1e-6)
    with pytest.raises(ValueError, match="snapshot"):
        agent._adjust_encoding({"ctrl": torch.zeros(1, 5, 7, 3)}, None)


def test_oracle_future_occupancy_moves_the_actors_at_their_velocity(scene):
    moving = [a for a in scene.actors if a.kind == "vehicle" and np.linalg.norm(a.velocity) > 2]
    assert moving
    a = moving[0]
    ahead = a.position + 1.0 * a.velocity  # where it will be in 1 s
    o, rot = scene.ego.position, scene.ego.rotation
    pts = np.stack([rot.T @ (p - o) for p in (a.position, ahead)])
    now = present_classes(scene, pts)
    later = present_classes(scene, pts, ahead=1.0)
    assert now[0] == OBSTACLE and later[1] == OBSTACLE
    assert later[0] != OBSTACLE or np.linalg.norm(a.velocity) * 1.0 < a.size[0]


def test_oracle_obstacles_brake_like_the_expert_on_the_same_state(scene):
    from expert.autopilot import Autopilot
    from nmr_env.labels import BRAKE_CAUSES

    heads = {"brake_logits": torch.zeros(1, len(BRAKE_CAUSES)),
             "light_logits": torch.zeros(1, 4), "light_distance": torch.zeros(1)}  # fmt: skip
    teacher = Autopilot()
    teacher.control(scene)
    got = OracleAgent("planar", parts=("obstacles",))._adjust_decision(heads, scene)
    p = torch.softmax(got["brake_logits"][0], -1)
    assert BRAKE_CAUSES[int(p.argmax())] == (teacher.brake_cause or "none")
    assert float(p.max()) == pytest.approx(1.0)
    torch.testing.assert_close(got["light_logits"], heads["light_logits"])  # not its part
    lights = OracleAgent("planar", parts=("lights",))._adjust_decision(heads, scene)
    for cause in ("none", "pedestrian", "vehicle"):  # the model's own
        assert float(lights["brake_logits"][0, BRAKE_CAUSES.index(cause)]) == 0.0
