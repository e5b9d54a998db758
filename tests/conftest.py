import gymnasium as gym
import pytest

import nmr_env  # noqa: F401


@pytest.fixture
def state_env():
    """A state-only graded env on a fixed town (fast)."""
    env = gym.make("NMR-Graded-v0", cameras=None, town_seed=3)
    try:
        yield env
    finally:
        env.close()
