"""What a collection records (``nmr collect``): one frozen dataclass, validated.

Imports no simulator, dataset or image library, so the CLI can build its options from it cheaply.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from nmr_env.config import ROUTE_LENGTHS
from nmr_env.splits import split_seeds
from nmr_env.suites import (
    GRADED_MAX_GRADE,
    HILLS_MAX_GRADE,
    MAX_GRADE_LIMIT,
    ROUTE_LENGTH,
    SUITE_WORLDS,
    check_hills_grade,
)
from nmr_env.terrain import check_relief

#: Who can drive a collection: the expert, or a learned agent labelled by the expert.
DRIVERS = ("expert", "nmr", "planar")


@dataclass(frozen=True)
class CollectConfig:
    """What to collect (everything that decides the dataset's content; not where or how fast).

    Attributes:
        episodes: episodes in the plan.
        town_seeds: a split name (``train``, ``val``, ``test``), a range ``A-B`` (B exclusive)
            or a comma-separated list.
        flat_fraction: share of episodes in flat towns (the rest graded).
        perturb_fraction: share of episodes with perturbation spells.
        seed: draws the plan.
        route_length: length of each episode's route [m].
        max_grade: terrain gradient bound of the graded towns [m/m].
        relief: the graded towns' terrain: ``rolling`` (training), ``crest`` (for evaluation
            data) or ``hills`` (:data:`nmr_env.terrain.RELIEF_NAMES`).
        hills_fraction: share of the graded (not flat) episodes driven in Hills towns instead
            (``relief="hills"`` at :data:`nmr_env.suites.HILLS_MAX_GRADE`): a rolling and Hills
            mix for training.
        hard_fraction: share of the Hills episodes driven in the hard protocol's world instead
            (:data:`nmr_env.suites.SUITE_WORLDS` ``["hard"]``: one lane each way, denser
            traffic and walkers, a scenario event every ~150 m; at this ``route_length``), so
            the expert demonstrates the events.
        cameras: surround cameras (0: a state-only dataset).
        signal_camera: record the rig's signal camera too (``EnvConfig.signal_camera``; a
            dataset recorded before it existed resumes only with it off).
        max_steps: cap on an episode's steps (0: until the route ends).
        driver: who drives: ``expert``, or a learned agent (``nmr``, ``planar``) whose states
            the expert labels with its counterfactual future (on-policy rows, DAgger; no
            perturbation spells).
        beta: with a learned driver, the probability that a spell of 1-3 s executes the
            expert's action instead (1: the expert drives throughout).
        checkpoint_sha256: SHA-256 of the learned driver's checkpoint (set from ``--ckpt``).
        counterfactual: label every row's future with the expert's counterfactual 2 s from
            that state (always so with a learned driver), so perturbed rows keep their
            waypoint labels (``clean_future`` 1).
    """

    episodes: int = 20
    town_seeds: str = "train"
    flat_fraction: float = 0.25
    perturb_fraction: float = 0.3
    seed: int = 0
    route_length: float = ROUTE_LENGTH
    max_grade: float = GRADED_MAX_GRADE
    relief: str = "rolling"
    hills_fraction: float = 0.0
    hard_fraction: float = 0.0
    cameras: int = 4
    signal_camera: bool = True
    max_steps: int = 0
    driver: str = "expert"
    beta: float = 0.0
    checkpoint_sha256: str = ""
    counterfactual: bool = False

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        for name in ("flat_fraction", "perturb_fraction", "hills_fraction", "hard_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if self.cameras < 0:
            raise ValueError(f"cameras must be >= 0, got {self.cameras}")
        if self.max_steps < 0:
            raise ValueError(f"max_steps must be >= 0, got {self.max_steps}")
        low, high = ROUTE_LENGTHS
        if not low <= self.route_length <= high:
            raise ValueError(
                f"route_length must be in [{low:g}, {high:g}] m, got {self.route_length}"
            )
        if not 0.0 <= self.max_grade <= MAX_GRADE_LIMIT:
            raise ValueError(f"max_grade must be in [0, {MAX_GRADE_LIMIT:g}], got {self.max_grade}")
        check_relief(self.relief)
        check_hills_grade(self.max_grade, self.relief)
        if self.driver not in DRIVERS:
            raise ValueError(f"driver must be one of {DRIVERS}, got {self.driver!r}")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {self.beta}")
        if self.driver != "expert" and not self.cameras:
            raise ValueError("a learned driver needs images: cameras must be >= 1")
        self.town_seed_list()  # validates

    def terrain(self, flat: bool, hills: bool) -> dict:
        """The env's terrain options of an episode: ``{"flat", "max_grade", "relief"}``."""
        if hills and not flat:
            return {"flat": False, "max_grade": HILLS_MAX_GRADE, "relief": "hills"}
        return {"flat": flat, "max_grade": self.max_grade, "relief": self.relief}

    def env_options(self, flat: bool, hills: bool, hard: bool = False) -> dict:
        """The env's options of an episode beyond its seeds and route length.

        Its :meth:`terrain`, and for a ``hard`` Hills episode the hard protocol's world.
        """
        options = self.terrain(flat, hills)
        if hard and hills and not flat:
            world = asdict(SUITE_WORLDS["hard"])
            world.pop("route_length")
            options.update(world)
        return options

    @property
    def on_policy(self) -> bool:
        """Whether a learned agent drives (the rows are labelled counterfactually)."""
        return self.driver != "expert"

    def town_seed_list(self) -> list[int]:
        """The town seeds episodes are drawn from."""
        spec = self.town_seeds.strip()
        if spec.isalpha():
            return list(split_seeds(spec))
        bad = f"town_seeds must be a split (train, val, test), a range A-B or a list: {spec!r}"
        if "-" in spec and "," not in spec:
            try:
                a, b = (int(v) for v in spec.split("-"))
            except ValueError:
                raise ValueError(bad) from None
            if b <= a:
                raise ValueError(
                    f"town_seeds range {spec!r} names no town: A-B is half-open (B exclusive), "
                    f"so B must exceed A; for town {a} alone write '{a}' or '{a}-{a + 1}'"
                )
            return list(range(a, b))
        try:
            seeds = [int(v) for v in spec.split(",") if v.strip()]
        except ValueError:
            raise ValueError(bad) from None
        if not seeds or min(seeds) < 0:
            raise ValueError(f"town_seeds must name non-negative seeds, got {spec!r}")
        return seeds
