"""The terrains of the benchmark suites and the environment ids: one home for their grades.

* **Graded**: roads over a heightfield whose gradient is bounded by :data:`GRADED_MAX_GRADE`
  (the training towns' terrain, and every option's default).
* **Flat**: the same layouts with ``h ≡ 0`` (the paired control of Graded).
* **Steep**: :data:`STEEP_MAX_GRADE`, beyond anything in training.
* **Crest**: Graded's gradient bound on the ``crest`` relief (:data:`nmr_env.terrain.RELIEFS`):
  shorter crests and sags, where one plane through the car misplaces the road ahead most (the
  road 25 m ahead is inclined to the road under the car by 2.9° median against Graded's 1.0°);
  never in training.
* **Hills**: the ``hills`` relief (:mod:`nmr_env.streets`): a steep street grid whose blocks
  climb at up to :data:`HILLS_MAX_GRADE` between tabled junctions, so every junction is a crest
  or a sag of the block's grade.
"""

from __future__ import annotations

from dataclasses import dataclass

GRADED_MAX_GRADE = 0.12  # [m/m] gradient bound of graded towns (training, Graded suite)
STEEP_MAX_GRADE = 0.18  # [m/m] gradient bound of the Steep suite
MAX_GRADE_LIMIT = 0.5  # [m/m] beyond this no town is generated for a suite or a collection
HILLS_MAX_GRADE = 0.30  # [m/m] the steepest block of a Hills town (the Hills suite's default)
#: [m/m] the steepest block grade the ``hills`` relief accepts (31.5 %: Filbert St, San Francisco)
HILLS_GRADE_LIMIT = 0.35
#: [m] the length of a benchmark route, and the env's and a collection's default.
ROUTE_LENGTH = 300.0
#: Routes per suite of ``nmr bench`` and ``nmr results`` (the quick loop; figures use 40+).
SUITE_ROUTES = 20


@dataclass(frozen=True)
class SuiteTerrain:
    """The terrain of a suite.

    Attributes:
        max_grade: gradient bound of the terrain [m/m] (the env option; ignored when flat).
        flat: zero terrain height.
        relief: the terrain's wave shape (the env option).
    """

    max_grade: float
    flat: bool
    relief: str = "rolling"


#: Suite name → terrain.
SUITES: dict[str, SuiteTerrain] = {
    "graded": SuiteTerrain(GRADED_MAX_GRADE, flat=False),
    "flat": SuiteTerrain(GRADED_MAX_GRADE, flat=True),
    "steep": SuiteTerrain(STEEP_MAX_GRADE, flat=False),
    "crest": SuiteTerrain(GRADED_MAX_GRADE, flat=False, relief="crest"),
    "hills": SuiteTerrain(HILLS_MAX_GRADE, flat=False, relief="hills"),
}


def check_hills_grade(max_grade: float, relief: str) -> None:
    """``ValueError`` naming ``max_grade`` if a ``hills`` town's grade exceeds the limit."""
    if relief == "hills" and max_grade > HILLS_GRADE_LIMIT:
        raise ValueError(
            f"invalid value for 'max_grade': {max_grade!r}; the hills relief accepts up to "
            f"{HILLS_GRADE_LIMIT}"
        )


def grade_bound(max_grade: float, flat: bool) -> float:
    """The gradient bound [m/m] of a terrain with option ``max_grade``: 0 when ``flat``."""
    return 0.0 if flat else max_grade


def suite_terrain(name: str) -> SuiteTerrain:
    """The terrain of the suite ``name``; ``ValueError`` naming the valid suites."""
    try:
        return SUITES[name]
    except KeyError:
        raise ValueError(f"unknown suite {name!r}; valid: {', '.join(SUITES)}") from None
