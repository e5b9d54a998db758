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
* **Hard**: the hard protocol: Hills terrain with one lane each way, longer routes
  (:data:`HARD_ROUTE_LENGTH`), denser traffic and walkers, and a scenario event
  (:mod:`nmr_env.events`) every :data:`EVENT_SPACING` metres of route.

A suite's world (:class:`SuiteWorld`) holds the env options beyond the terrain; every suite but
Hard keeps the env's defaults, and scenario events can be switched on for any suite.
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
#: [m] the length of a Hard route: four events each, 50 routes of a learned agent in 45 min.
HARD_ROUTE_LENGTH = 600.0
#: [m] mean route distance between two scenario events where a suite has them.
EVENT_SPACING = 150.0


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
    "hard": SuiteTerrain(HILLS_MAX_GRADE, flat=False, relief="hills"),
}


@dataclass(frozen=True)
class SuiteWorld:
    """The env options of a suite beyond its terrain (the defaults are the env's).

    Attributes:
        route_length: length of each route [m].
        lanes_per_direction: lanes each way on every road.
        traffic_density: background vehicles per kilometre of lane [1/km].
        num_walkers: sidewalk walkers.
        num_jaywalkers: pedestrians that cross mid-block.
        event_spacing: mean route distance between scenario events [m]; 0: none.
    """

    route_length: float = ROUTE_LENGTH
    lanes_per_direction: int = 2
    traffic_density: float = 4.0
    num_walkers: int = 10
    num_jaywalkers: int = 3
    event_spacing: float = 0.0


#: Suite name → world; a suite absent here has the env's defaults.
SUITE_WORLDS: dict[str, SuiteWorld] = {
    "hard": SuiteWorld(
        route_length=HARD_ROUTE_LENGTH,
        lanes_per_direction=1,
        traffic_density=8.0,
        num_walkers=20,
        num_jaywalkers=5,
        event_spacing=EVENT_SPACING,
    ),
}


def suite_world(name: str) -> SuiteWorld:
    """The world of the suite ``name`` (the env's defaults unless :data:`SUITE_WORLDS` says)."""
    suite_terrain(name)  # validates the name
    return SUITE_WORLDS.get(name, SuiteWorld())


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
