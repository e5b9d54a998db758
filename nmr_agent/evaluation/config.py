"""Options of the closed-loop commands: ``nmr bench``, ``trace``, ``results`` and ``drive``.

One frozen, validated dataclass each, as ``TrainConfig`` and ``CollectConfig`` are for
``nmr train`` and ``nmr collect``: the CLI's options are their fields
(:func:`nmr_agent.cli_options.config_options`). The benchmark's defaults (routes per suite,
route length) have one home, :mod:`nmr_env.suites`. Imports no simulator or torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from nmr_agent.driving.registry import AGENTS, learned_kind
from nmr_env.config import ROUTE_LENGTHS
from nmr_env.suites import MAX_GRADE_LIMIT, SUITE_ROUTES, SUITES, suite_terrain


def _check_agent(agent: str, ckpt: str, name: str = "agent") -> None:
    if agent not in AGENTS:
        raise ValueError(f"{name}: unknown agent {agent!r}; available: {', '.join(AGENTS)}")
    if ckpt and not Path(ckpt).is_file():
        raise ValueError(f"ckpt: checkpoint {ckpt} does not exist")
    if ckpt and learned_kind(agent) is None:
        raise ValueError(f"ckpt applies to learned agents, not to {agent!r}")


def _check_suite(suite: str, name: str = "suite") -> None:
    if suite not in SUITES:
        raise ValueError(f"{name}: unknown suite {suite!r}; available: {', '.join(SUITES)}")


def _check_routes(routes: int) -> None:
    if routes < 1:
        raise ValueError(f"routes must be >= 1, got {routes}")


def _check_route_length(route_length: float) -> None:
    low, high = ROUTE_LENGTHS
    if route_length and not low <= route_length <= high:
        raise ValueError(
            f"route_length must be 0 (the suite's) or in [{low:g}, {high:g}] m, got {route_length}"
        )


def _check_backend(backend: str) -> None:
    if backend not in ("processes", "ray"):
        raise ValueError(f"backend: unknown {backend!r}; valid: processes, ray")


@dataclass(frozen=True)
class BenchConfig:
    """A closed-loop benchmark run (``nmr bench``).

    Attributes:
        agent: the driver: expert, nmr, planar (the shipped checkpoints by default), or a
            privileged-perception oracle: nmr-oracle, nmr-oracle-lights, nmr-oracle-obstacles,
            nmr-oracle-surface, planar-oracle, planar-oracle-lights, planar-oracle-obstacles.
        ckpt: checkpoint of a learned agent (empty: the shipped one).
        suite: the route suite: graded, flat, steep, crest, hills or hard.
        routes: routes in the suite (route i is the same for any larger number).
        first_route: drive only routes from this index on (a run of a suite's later routes,
            to pair with one of its first; 0: all).
        seed: draws the suite's towns and episode seeds.
        max_grade: override of the suite's max_grade [m/m] (0: the suite's).
        route_length: length of each route [m] (0: the suite's; 300, hard 600).
        events: switch the scenario events on (the hard suite always has them).
        workers: worker processes or Ray CPUs (0: all cores).
        backend: processes (this machine) or ray (a Ray cluster, RAY_ADDRESS).
        video: write videos of the chosen routes into this folder (empty: none).
        video_routes: route indices with a video.
    """

    agent: str = "expert"
    ckpt: str = ""
    suite: str = "graded"
    routes: int = SUITE_ROUTES
    first_route: int = 0
    seed: int = 0
    max_grade: float = 0.0
    route_length: float = 0.0
    events: bool = False
    workers: int = 0
    backend: str = "processes"
    video: str = ""
    video_routes: tuple[int, ...] = (0,)

    def __post_init__(self) -> None:
        _check_agent(self.agent, self.ckpt)
        _check_suite(self.suite)
        _check_routes(self.routes)
        _check_route_length(self.route_length)
        _check_backend(self.backend)
        if self.max_grade and not 0 < self.max_grade < MAX_GRADE_LIMIT:
            raise ValueError(f"max_grade must be in (0, {MAX_GRADE_LIMIT:g}), got {self.max_grade}")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0, got {self.workers}")
        if not 0 <= self.first_route < self.routes:
            raise ValueError(
                f"first_route must be in [0, routes = {self.routes}), got {self.first_route}"
            )

    def suite_of(self):
        """The :class:`~nmr_agent.evaluation.bench.Suite` this run drives."""
        from nmr_agent.evaluation.bench import Suite

        return Suite(self.suite, self.routes, self.seed, self.route_length or None,
                     self.max_grade or None, self.events, self.first_route)  # fmt: skip


@dataclass(frozen=True)
class TraceConfig:
    """One benchmark route traced step by step (``nmr trace``).

    Attributes:
        agent: the driver (any of ``nmr bench``'s).
        ckpt: checkpoint of a learned agent (empty: the shipped one).
        suite: the route suite.
        route: the route's index in the suite.
        routes: routes in the suite (as drawn by nmr bench).
        seed: draws the suite's towns and episode seeds.
        every: steps between printed rows (0.1 s each).
        start: first simulation time printed [s].
        stop: last simulation time printed [s].
        max_steps: cap on the route's steps (0: none).
    """

    agent: str = "nmr"
    ckpt: str = ""
    suite: str = "graded"
    route: int = 0
    routes: int = SUITE_ROUTES
    seed: int = 0
    every: int = 3
    start: float = 0.0
    stop: float = 1e9
    max_steps: int = 0

    def __post_init__(self) -> None:
        _check_agent(self.agent, self.ckpt)
        _check_suite(self.suite)
        _check_routes(self.routes)
        if not 0 <= self.route < self.routes:
            raise ValueError(f"route must be in [0, routes = {self.routes}), got {self.route}")
        if self.every < 1:
            raise ValueError(f"every must be >= 1, got {self.every}")
        if self.max_steps < 0:
            raise ValueError(f"max_steps must be >= 0, got {self.max_steps}")


@dataclass(frozen=True)
class ResultsConfig:
    """Every agent on every suite, paired by route (``nmr results``).

    Attributes:
        out: directory for results.{json,md,png}.
        routes: routes per suite.
        seed: draws the suites' routes.
        route_length: length of each route [m] (0: each suite's; 300, hard 600).
        agents: the agents (any of ``nmr bench``'s).
        suites: the suites.
        workers: worker processes or Ray CPUs (0: all cores).
        backend: processes (this machine) or ray (a Ray cluster, RAY_ADDRESS).
        nmr_ckpt: NMR checkpoint (empty: shipped); its oracles drive it too.
        planar_ckpt: planar checkpoint (empty: shipped).
        max_steps: cap on steps per route (0: none; smoke runs).
        across_machines: pair earlier runs in out from another machine (not bit-exact).
    """

    out: str = "results"
    routes: int = SUITE_ROUTES
    seed: int = 0
    route_length: float = 0.0
    agents: tuple[str, ...] = ("expert", "nmr", "planar")
    suites: tuple[str, ...] = ("graded", "flat", "steep", "crest", "hills", "hard")
    workers: int = 0
    backend: str = "processes"
    nmr_ckpt: str = ""
    planar_ckpt: str = ""
    max_steps: int = 0
    across_machines: bool = False

    def __post_init__(self) -> None:
        if not self.agents or not self.suites:
            raise ValueError("agents and suites must name at least one each")
        for agent in self.agents:
            _check_agent(agent, "", "agents")
        for suite in self.suites:
            _check_suite(suite, "suites")
        _check_routes(self.routes)
        _check_route_length(self.route_length)
        _check_backend(self.backend)
        for kind in ("nmr", "planar"):
            path = getattr(self, f"{kind}_ckpt")
            if path and not Path(path).is_file():
                raise ValueError(f"{kind}_ckpt: checkpoint {path} does not exist")

    def ckpts(self) -> dict[str, str]:
        """Model kind → checkpoint, for the kinds given one."""
        return {k: v for k, v in (("nmr", self.nmr_ckpt), ("planar", self.planar_ckpt)) if v}


@dataclass(frozen=True)
class DriveConfig:
    """The main job (``nmr drive``): one agent drives one route, with its video.

    Attributes:
        seed: episode seed (route, traffic, lights).
        town_seed: town seed (default: one of the test towns).
        agent: the driver (any of ``nmr bench``'s).
        ckpt: checkpoint of a learned agent (empty: the shipped one).
        out: MP4 video of the drive.
        route_length: route length [m] (0: the suite's).
        max_steps: stop after this many steps (0: until the route ends).
        still: also write the video's last frame as this PNG (empty: none).
        suite: the town's world, a suite's name (graded, flat, steep, crest, hills, hard).
    """

    seed: int = 0
    town_seed: int = 907
    agent: str = "nmr"
    ckpt: str = ""
    out: str = "runs/drive.mp4"
    route_length: float = 0.0
    max_steps: int = 0
    still: str = ""
    suite: str = "graded"

    def __post_init__(self) -> None:
        _check_agent(self.agent, self.ckpt)
        _check_route_length(self.route_length)
        suite_terrain(self.suite)  # validates
        if self.town_seed < 0 or self.max_steps < 0:
            raise ValueError("town_seed and max_steps must be >= 0")
