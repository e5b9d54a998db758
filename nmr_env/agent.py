"""The driver interface: an :class:`Agent` acts, and explains its last action.

Every driver (the expert, the learned agents, their oracles) implements :class:`Agent`. Whatever
looks at a driver from outside (the benchmark's failure attribution, ``nmr trace``, the video
panel, the coplanarity figure) reads only its :class:`Explanation`, never its internals.
Frames: ego frame, x forward, y left, z up [m].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from nmr_env.snapshot import WorldSnapshot

#: What holds the car back (:attr:`Explanation.stop_cause`): a red or yellow light, an obstacle on
#: the plan, an actor the learned brake head flags without a distance, a pedestrian or a vehicle
#: (the expert's own causes); ``""`` where nothing does.
STOP_CAUSES = ("", "red_light", "obstacle", "actor", "pedestrian", "vehicle")


@dataclass(frozen=True)
class ControlTerms:
    """The controller's terms of one step.

    Attributes:
        target_speed: the speed the plan asks for [m/s] (NaN where the driver has none),
            within ``speed_limit``.
        speed_limit: the cap on it from sight over the crests ahead [m/s] (``inf``: none).
        aim: the aim point ``(x, y)`` [m, ego frame] (``None`` where unknown).
        aim_angle: the heading to the aim point, route correction included [rad], left +.
        feedforward: the feed-forward acceleration [m/s²]: the grade's ``g·sin(θ)`` plus the
            observed resistance of a slope observer.
        follow_accel: the car-following law's acceleration behind the hazard [m/s²]
            (``None`` without a hazard at a distance).
        mode: ``drive``, ``follow`` (the hazard caps the acceleration), ``hazard_brake``,
            ``full_stop``, ``overspeed`` or ``reverse`` (backing off a body it pushes against)
            (``""`` where unknown).
    """

    target_speed: float = math.nan
    speed_limit: float = math.inf
    aim: tuple[float, float] | None = None
    aim_angle: float = math.nan
    feedforward: float = 0.0
    follow_accel: float | None = None
    mode: str = ""


@dataclass(frozen=True)
class BeliefMap:
    """A driver's belief over the ego region's grid at t = 0.

    Attributes:
        classes: semantic class per cell ``(nx, ny)`` (:data:`nmr_env.labels.CLASSES`).
        height: surface height per cell ``(nx, ny)`` [m] (``None`` for a planar belief).
    """

    classes: np.ndarray
    height: np.ndarray | None = None


@dataclass(frozen=True)
class Explanation:
    """Why a driver took its last action (ego frame [m]).

    Attributes:
        agent: the driver's kind: ``expert``, ``nmr`` or ``planar``.
        hazard: what it follows or stops for: ``red_light``, ``obstacle`` or ``""``.
        hazard_distance: front bumper to that hazard along the path [m] (``None``: none, or
            a stop in full without a distance).
        stop_cause: what holds the car back (:data:`STOP_CAUSES`).
        creeping: the controller creeps (unsticks itself after standing with nothing ahead).
        red_override: the creep overrides a predicted red held past any real red phase.
        committed: the car goes on through a yellow it judged too close to stop for.
        light: the believed state of the light governing its lane
            (:data:`nmr_env.labels.LIGHT_CLASSES`; ``""`` where the driver reads none).
        light_distance: front bumper to that light's stop line [m] (``None``: unknown).
        brake_cause: the most likely cause the expert would brake for, as the driver reads it
            (:data:`nmr_env.labels.BRAKE_CAUSES`; ``""`` where unknown).
        brake_p: p(the expert would brake) as the driver reads it (NaN where unknown).
        actor_p: p(the expert would brake for a pedestrian or a vehicle) as the driver reads it
            (NaN where unknown).
        waypoints: the planned waypoints ``(H, 3)`` (``None``: no plan).
        path: the predicted lane centre ahead ``(P, 3)`` (``None``: no path head).
        target: the route target the driver read ``(3,)``.
        grade: the pitch of the road ahead relative to the body [rad] as the driver reads it.
        surface: the predicted Bézier control net ``(5, 7, 3)`` (``None``: no surface).
        control: the controller's terms.
        belief: the driver's belief map on a grid of every ``stride``-th cell
            (``belief(stride)``; it costs a thousand queries, so it is computed on demand);
            ``None`` for a driver without one.
    """

    agent: str = ""
    hazard: str = ""
    hazard_distance: float | None = None
    stop_cause: str = ""
    creeping: bool = False
    red_override: bool = False
    committed: bool = False
    light: str = ""
    light_distance: float | None = None
    brake_cause: str = ""
    brake_p: float = math.nan
    actor_p: float = math.nan
    waypoints: np.ndarray | None = None
    path: np.ndarray | None = None
    target: np.ndarray | None = None
    grade: float = 0.0
    surface: np.ndarray | None = None
    control: ControlTerms = field(default_factory=ControlTerms)
    belief: Callable[[int], BeliefMap] | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.stop_cause not in STOP_CAUSES:
            raise ValueError(f"stop_cause must be one of {STOP_CAUSES}, got {self.stop_cause!r}")


class Agent(Protocol):
    """A driver.

    Attributes:
        privileged: whether :meth:`act` needs the world snapshot (the expert); learned agents
            see only the observation.
        needs_images: whether the observation must carry the camera images.
    """

    privileged: bool
    needs_images: bool

    def reset(self) -> None:
        """Forget per-episode state (integrators, memory)."""

    def act(self, obs: dict, snapshot: WorldSnapshot | None) -> np.ndarray:
        """``(steer, throttle, brake)`` for the observation ``obs``."""

    def explain(self) -> Explanation:
        """Why the last :meth:`act` did what it did (an empty explanation before the first)."""
