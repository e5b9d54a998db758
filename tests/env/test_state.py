"""Save and restore of the world: restore-then-step is bit-identical to an uninterrupted run."""

import copy

import gymnasium as gym
import numpy as np
import pytest

import nmr_env  # noqa: F401
from expert.autopilot import Autopilot
from nmr_env.labels import H_Z, Labeller


def _drive(env, expert, obs, steps, labeller=None):
    """``steps`` expert steps; per step the observation, reward, flags, info, snapshot arrays."""
    u = env.unwrapped
    trace = []
    for _ in range(steps):
        snap = u.snapshot()
        obs, reward, term, trunc, info = env.step(expert.act(obs, snap))
        actors = np.stack([a.position for a in snap.actors] + [snap.ego.position])
        lab = labeller.label(snap, [snap] * H_Z) if labeller else {}
        trace.append((obs, reward, term, trunc, info, actors, snap.time, lab))
    return trace


def _same(a, b):
    for (o1, r1, te1, tr1, i1, p1, t1, l1), (o2, r2, te2, tr2, i2, p2, t2, l2) in zip(
        a, b, strict=True
    ):
        assert sorted(o1) == sorted(o2)
        for k in o1:
            assert np.array_equal(o1[k], o2[k]), k
        assert (r1, te1, tr1, i1, t1) == (r2, te2, tr2, i2, t2)
        assert np.array_equal(p1, p2)
        for k in l1:
            assert np.array_equal(l1[k], l2[k]), k


@pytest.mark.slow
@pytest.mark.parametrize("cameras", [None, 5])
def test_restore_then_step_is_bit_identical(cameras):
    env = gym.make("NMR-Graded-v0", cameras=cameras, town_seed=2, camera_width=64,
                   camera_height=48)  # fmt: skip
    try:
        u = env.unwrapped
        obs, _ = env.reset(seed=3)
        expert = Autopilot(u.config.vehicle, u.config.policy_dt)
        expert.reset()
        _drive(env, expert, obs, 30)
        obs = u._observation()
        state, saved_expert = u.save_state(), copy.deepcopy(expert)
        labeller = Labeller() if cameras is None else None
        straight = _drive(env, copy.deepcopy(saved_expert), obs, 25, labeller)
        # An excursion elsewhere (full throttle, hard left, no images), then back.
        u.restore_state(state)
        with u.state_only():
            for _ in range(20):
                o, *_ = env.step(np.array([1.0, 1.0, 0.0]))
                assert "images" not in o
        u.restore_state(state)
        _same(straight, _drive(env, copy.deepcopy(saved_expert), obs, 25, labeller))
        # The state restores any number of times.
        u.restore_state(state)
        _same(straight, _drive(env, copy.deepcopy(saved_expert), obs, 25, labeller))
    finally:
        env.close()


def test_state_of_another_episode_is_refused(state_env):
    state_env.reset(seed=0)
    state = state_env.unwrapped.save_state()
    state_env.reset(seed=1)
    with pytest.raises(ValueError, match="another episode"):
        state_env.unwrapped.restore_state(state)
    with pytest.raises(ValueError, match="WorldState"):
        state_env.unwrapped.restore_state({"ego": None})


def test_steps_without_images_move_only_the_bodies_near_the_ego():
    import pybullet as p

    from nmr_env.env import CONTACT_REACH

    env = gym.make("NMR-Graded-v0", cameras=5, town_seed=2, camera_width=64, camera_height=48)
    try:
        u = env.unwrapped
        obs, _ = env.reset(seed=3)
        expert = Autopilot(u.config.vehicle, u.config.policy_dt)

        def misplaced() -> tuple[int, int]:
            """Bodies away from their actor's ground point: (near the ego, far from it)."""
            ego = np.array([u.ego.x, u.ego.y])
            near = far = 0
            for k, actor_id in enumerate(u._moving_actors()[0]):
                body = u.scene._actor_body[actor_id]
                xy = np.array(p.getBasePositionAndOrientation(body, u.scene.client)[0][:2])
                if np.linalg.norm(xy - u._moving_origin[k, :2]) > 0.3:  # lift along the normal
                    dist = np.linalg.norm(u._moving_origin[k, :2] - ego)
                    near, far = near + (dist < CONTACT_REACH), far + (dist >= CONTACT_REACH)
            return near, far

        with u.state_only():
            for _ in range(40):
                obs, *_ = u.step(expert.act(obs, u.snapshot()))
                near, far = misplaced()
                assert near == 0
        assert far > 0  # walkers and traffic away from the ego were left where they were
        u.camera_images()  # rendering first moves every body to its pose
        assert misplaced() == (0, 0)
    finally:
        env.close()
