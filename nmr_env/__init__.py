"""NMR's world: graded towns with traffic, lights and pedestrians as Gymnasium environments.

Registered ids (options are ``gym.make`` keywords, see :class:`nmr_env.config.EnvConfig`):

* ``NMR-Graded-v0``: roads over a heightfield with grades up to ``max_grade = 0.12``.
* ``NMR-Flat-v0``: the same layouts with ``h ≡ 0`` (the paired control).
* ``NMR-Crest-v0``: the same grade bound over shorter crests and sags (``relief="crest"``).
* ``NMR-Hills-v0``: a steep street grid, blocks up to 30 % between tabled junctions
  (``relief="hills"``, ``max_grade = 0.30``).

Importing the package registers the ids and loads neither pybullet nor highway-env: the
environment class is imported when ``gym.make`` (or ``nmr_env.NMRDrivingEnv``) needs it.
"""

from dataclasses import asdict
from typing import Any

from gymnasium.envs.registration import register

from nmr_env.config import EnvConfig
from nmr_env.suites import SUITE_WORLDS, SUITES

ENTRY_POINT = "nmr_env.env:NMRDrivingEnv"

register(
    id="NMR-Graded-v0", entry_point=ENTRY_POINT, kwargs={"max_grade": SUITES["graded"].max_grade}
)
register(id="NMR-Flat-v0", entry_point=ENTRY_POINT, kwargs={"flat": True})
register(
    id="NMR-Crest-v0",
    entry_point=ENTRY_POINT,
    kwargs={"max_grade": SUITES["crest"].max_grade, "relief": SUITES["crest"].relief},
)

register(
    id="NMR-Hills-v0",
    entry_point=ENTRY_POINT,
    kwargs={"max_grade": SUITES["hills"].max_grade, "relief": SUITES["hills"].relief},
)

register(
    id="NMR-Hard-v0",
    entry_point=ENTRY_POINT,
    kwargs={"max_grade": SUITES["hard"].max_grade, "relief": SUITES["hard"].relief,
            **asdict(SUITE_WORLDS["hard"])},
)  # fmt: skip

__all__ = ["EnvConfig", "NMRDrivingEnv"]


def __getattr__(name: str) -> Any:
    if name == "NMRDrivingEnv":
        from nmr_env.env import NMRDrivingEnv

        return NMRDrivingEnv
    raise AttributeError(f"module 'nmr_env' has no attribute {name!r}")
