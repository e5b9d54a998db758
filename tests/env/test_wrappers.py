import warnings

import gymnasium as gym
import numpy as np
import pytest

from nmr_env.wrappers import CameraKeys, SignedPedal, sb3_wrap

sb3 = pytest.importorskip("stable_baselines3")


def _env(**kw):
    return gym.make("NMR-Graded-v0", town_seed=3, route_length=60.0, **kw)


@pytest.mark.parametrize("env_id", ["NMR-Graded-v0", "NMR-Flat-v0"])
def test_check_env_gives_no_advisory_on_the_wrapped_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = sb3_wrap(gym.make(env_id, town_seed=3, route_length=60.0))
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env, warn=True)
        advisories = [str(w.message) for w in caught if "stable_baselines3" in w.filename]
        assert advisories == []
    finally:
        env.close()


def test_camera_keys_split_the_images_and_the_mosaic_lays_them_side_by_side():
    env = _env()
    try:
        obs, _ = env.reset(seed=0)
        keyed = CameraKeys(env)
        split = keyed.observation(obs)
        names = env.unwrapped.rig.names
        assert set(names) <= set(split) and "images" not in split
        for k, name in enumerate(names):
            assert keyed.observation_space[name].shape == (96, 128, 3)
            np.testing.assert_array_equal(split[name], obs["images"][k])
        mosaic = CameraKeys(env, "mosaic").observation(obs)["mosaic"]
        assert mosaic.shape == (96, 128 * len(names), 3)
        np.testing.assert_array_equal(mosaic[:, 128:256], obs["images"][1])
        with pytest.raises(ValueError, match="layout"):
            CameraKeys(env, "grid")
    finally:
        env.close()


def test_the_signed_pedal_is_throttle_forward_and_brake_back(state_env):
    pedal = SignedPedal(state_env)
    assert pedal.action_space.low.tolist() == [-1, -1] and pedal.action_space.high.tolist() == [
        1,
        1,
    ]
    np.testing.assert_array_equal(pedal.action(np.array([0.25, 0.5])), [0.25, 0.5, 0.0])
    np.testing.assert_array_equal(pedal.action(np.array([-0.25, -0.5])), [-0.25, 0.0, 0.5])
    np.testing.assert_array_equal(pedal.action(np.array([2.0, -3.0])), [1.0, 0.0, 1.0])
    assert sb3_wrap(state_env).observation_space == state_env.observation_space  # no cameras


@pytest.mark.slow
def test_sb3_ppo_with_a_multi_input_policy_runs_on_the_images():
    from stable_baselines3 import PPO

    env = sb3_wrap(_env())
    try:
        model = PPO("MultiInputPolicy", env, n_steps=8, batch_size=8, n_epochs=1, seed=0,
                    device="cpu")  # fmt: skip
        model.learn(total_timesteps=8)
        obs, _ = env.reset(seed=1)
        action, _ = model.predict(obs, deterministic=True)
        assert action.shape == (2,) and np.all(np.abs(action) <= 1)
    finally:
        env.close()
