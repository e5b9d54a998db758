import gymnasium as gym
import numpy as np
import pytest

import nmr_env  # noqa: F401


@pytest.mark.parametrize(
    "action, match",
    [
        ([np.nan, 0.5, 0.0], "finite"),
        ([0.0, np.inf, 0.0], "finite"),
        ([0.0, 0.5], "shape"),
        (np.zeros((1, 3)), "shape"),
        ("go", "3 numbers|shape"),
    ],
)
def test_bad_action_raises(state_env, action, match):
    state_env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        state_env.step(action)


def test_out_of_bounds_action_is_clipped(state_env):
    state_env.reset(seed=0)
    state_env.step(np.array([5.0, 3.0, -1.0]))
    # Clipped to full throttle, no brake: the car moves forward.
    for _ in range(5):
        _, _, _, _, info = state_env.step(np.array([0.0, 9.0, -4.0]))
    assert info["speed"] > 0.5


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"max_grade": -0.1}, "max_grade"),
        ({"cameras": 0}, "cameras"),
        ({"traffic_density": -1.0}, "traffic_density"),
        ({"num_walkers": -2}, "num_walkers"),
        ({"no_such_option": 1}, "no_such_option"),
        ({"cameras": "x"}, "'cameras': 'x'; expected int | None"),
        ({"grid": (3, "a")}, "grid"),
        ({"max_grade": "steep"}, "'max_grade'.*expected float"),
        ({"flat": "yes"}, "'flat'.*expected bool"),
    ],
)
def test_bad_options_name_the_field(kwargs, name):
    with pytest.raises(ValueError, match=name):
        gym.make("NMR-Graded-v0", **kwargs)


def test_bad_reset_option(state_env):
    with pytest.raises(ValueError, match="colour"):
        state_env.reset(seed=0, options={"colour": "red"})
    with pytest.raises(ValueError, match="town_seed"):
        state_env.reset(seed=0, options={"town_seed": -3})


def test_step_before_reset():
    env = gym.make("NMR-Graded-v0", cameras=None, disable_env_checker=True)
    try:
        with pytest.raises(RuntimeError, match="reset"):
            env.unwrapped.step(np.zeros(3))
    finally:
        env.close()


def test_step_after_close_says_the_env_is_closed():
    env = gym.make("NMR-Graded-v0", cameras=None)
    env.reset(seed=0)
    env.close()
    with pytest.raises(gym.error.ClosedEnvironmentError, match="closed"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(gym.error.ClosedEnvironmentError, match="closed"):
        env.reset(seed=0)
