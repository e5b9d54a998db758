import gc
import warnings

import gymnasium as gym
import numpy as np
import psutil
import pybullet as p
import pytest
from gymnasium.utils.env_checker import check_env

import nmr_env  # noqa: F401
from expert.autopilot import Autopilot


@pytest.mark.parametrize("env_id", ["NMR-Graded-v0", "NMR-Flat-v0"])
def test_check_env_without_warnings(env_id):
    env = gym.make(env_id, render_mode="rgb_array", town_seed=1)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped, skip_render_check=False)
    finally:
        env.close()


def _rollout(seed, steps, **kwargs):
    env = gym.make("NMR-Graded-v0", **kwargs)
    try:
        obs, _ = env.reset(seed=seed)
        trace = [obs]
        driver = Autopilot()
        for _ in range(steps):
            obs, reward, terminated, truncated, info = env.step(
                driver.control(env.unwrapped.snapshot())
            )
            trace.append((obs, reward, terminated, truncated, info))
            if terminated or truncated:
                break
        return trace
    finally:
        env.close()


def _flatten(trace):
    out = []
    for item in trace:
        if isinstance(item, dict):
            out += [item[k] for k in sorted(item)]
        else:
            obs, reward, term, trunc, info = item
            out += [obs[k] for k in sorted(obs)] + [reward, term, trunc, repr(info)]
    return out


@pytest.mark.slow
def test_same_seed_same_rollout_with_cameras():
    a, b = _rollout(5, 200), _rollout(5, 200)
    assert len(a) == len(b) == 201
    for x, y in zip(_flatten(a), _flatten(b), strict=True):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y


def test_different_seeds_differ():
    a, b = _rollout(5, 20, cameras=None), _rollout(6, 20, cameras=None)
    differs = False
    for x, y in zip(_flatten(a), _flatten(b), strict=False):
        same = np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y
        differs |= not same
    assert differs


def test_async_vector_env():
    envs = gym.vector.AsyncVectorEnv(
        [lambda: gym.make("NMR-Graded-v0", town_seed=2, camera_width=32, camera_height=24)] * 2
    )
    try:
        obs, _ = envs.reset(seed=[0, 1])
        assert obs["images"].shape == (2, 6, 24, 32, 3)  # four surround, narrow, signal
        obs, reward, term, trunc, info = envs.step(
            np.tile([0.0, 0.5, 0.0], (2, 1)).astype(np.float32)
        )
        assert reward.shape == (2,) and obs["speed"].shape == (2, 1)
    finally:
        envs.close()


@pytest.mark.slow
def test_close_releases_pybullet_and_memory_is_bounded():
    proc = psutil.Process()

    def cycle(seed):
        env = gym.make("NMR-Graded-v0", cameras=None, town_seed=seed % 3)
        env.reset(seed=seed)
        env.step(np.array([0.0, 0.5, 0.0]))
        client = env.unwrapped.scene.client
        env.close()
        assert not p.isConnected(physicsClientId=client)

    for k in range(10):  # warm caches (towns, imports)
        cycle(k)
    gc.collect()
    before = proc.memory_info().rss
    for k in range(200):
        cycle(k)
    gc.collect()
    grown = (proc.memory_info().rss - before) / 2**20
    assert grown < 50, f"memory grew by {grown:.1f} MB over 200 resets and closes"


@pytest.mark.slow
def test_repeated_resets_with_cameras_keep_memory_bounded():
    proc = psutil.Process()
    env = gym.make("NMR-Graded-v0", camera_width=32, camera_height=24)
    try:
        for k in range(5):
            env.reset(seed=k, options={"town_seed": k % 3})
        before = proc.memory_info().rss
        for k in range(40):
            env.reset(seed=k, options={"town_seed": k % 3})
        grown = (proc.memory_info().rss - before) / 2**20
        assert grown < 50, f"memory grew by {grown:.1f} MB over 40 town rebuilds"
    finally:
        env.close()


def test_observation_matches_design():
    env = gym.make("NMR-Graded-v0", town_seed=4)
    try:
        obs, info = env.reset(seed=0)
        assert obs["images"].shape == (6, 96, 128, 3) and obs["images"].dtype == np.uint8
        assert obs["speed"].shape == (1,) and obs["target_point"].shape == (3,)
        assert obs["images"].std() > 5  # a rendered scene, not a blank image
        # The first target lies ahead on the route, tens of metres away; the next one is the
        # route target after it, in the same ego frame.
        assert 10 < obs["target_point"][0] < 45
        u = env.unwrapped
        world = [np.array([*xy, u.town.terrain.height(*xy)]) for xy in u.route.targets[:2]]
        seen = np.linalg.norm(obs["next_target_point"] - obs["target_point"])
        assert seen == pytest.approx(np.linalg.norm(world[1] - world[0]), abs=1e-3)
        for key in ("speed", "route_progress", "infractions", "score", "rewards"):
            assert key in info
    finally:
        env.close()


def test_render_mosaic():
    env = gym.make("NMR-Graded-v0", render_mode="rgb_array", town_seed=4)
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        assert frame.shape[1] > frame.shape[0]  # cameras beside the map
    finally:
        env.close()


def test_env_spec_pickles():
    import pickle

    env = gym.make("NMR-Flat-v0", cameras=None, town_seed=0)
    try:
        spec = pickle.loads(pickle.dumps(env.spec))
        assert spec.id == "NMR-Flat-v0" and spec.kwargs["flat"] is True
    finally:
        env.close()
