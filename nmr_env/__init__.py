"""NMR's world: graded towns with traffic, lights and pedestrians as Gymnasium environments.

Registered ids (options are ``gym.make`` keywords, see :class:`nmr_env.config.EnvConfig`):

* ``NMR-Graded-v0``: roads over a heightfield with grades up to ``max_grade = 0.12``.
* ``NMR-Flat-v0``: the same layouts with ``h ≡ 0`` (the paired control).
"""

from gymnasium.envs.registration import register

from nmr_env.config import EnvConfig
from nmr_env.env import NMRDrivingEnv

register(id="NMR-Graded-v0", entry_point="nmr_env.env:NMRDrivingEnv", kwargs={"max_grade": 0.12})
register(id="NMR-Flat-v0", entry_point="nmr_env.env:NMRDrivingEnv", kwargs={"flat": True})

__all__ = ["EnvConfig", "NMRDrivingEnv"]
