"""Route scoring after the CARLA Leaderboard 1.0: completion, infraction penalty, driving score.

Per route: ``R`` = route completion [%]; ``P`` = product of the penalty factors of every
infraction, times ``1 - off_road_fraction``; driving score ``DS = R · P``. Over a suite:
``DS = mean(R·P)``, ``RC = mean(R)``, ``IS = mean(P)``. Yellow counts as red.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

#: Penalty factor of each infraction type (Leaderboard 1.0).
PENALTIES: dict[str, float] = {
    "collision_pedestrian": 0.50,
    "collision_vehicle": 0.60,
    "collision_static": 0.65,
    "red_light": 0.70,
}

#: Reward weights: progress [1/m] and the cost of each infraction and of off-road metres.
REWARD_PROGRESS = 1.0
REWARD_INFRACTION = {
    "collision_pedestrian": -50.0,
    "collision_vehicle": -40.0,
    "collision_static": -35.0,
    "red_light": -30.0,
}
REWARD_OFF_ROAD = -1.0  # per metre driven off the road

#: Ways a route can end (the env's ``info["end_reason"]``).
END_REASONS = ("completed", "route_deviation", "blocked", "timeout")
#: The end of a drive that a caller's step cap stopped before the route ended (collection's
#: ``max_steps``, ``nmr trace --max-steps``): not one of the env's :data:`END_REASONS`.
STEP_LIMIT = "step_limit"

ROUTE_DEVIATION = 30.0  # [m] from the route ends the episode
BLOCKED_SPEED = 0.1  # [m/s]
BLOCKED_TIME = 90.0  # [s] below BLOCKED_SPEED ends the episode
TIMEOUT_PER_METRE = 0.8  # [s/m]
TIMEOUT_SLACK = 5.0  # [s]
COMPLETION_TOLERANCE = 2.0  # a route within this many metres of its end is complete [m]


@dataclass(frozen=True)
class Infraction:
    """One infraction, as reported in ``info["infractions"]``.

    Attributes:
        kind: a key of :data:`PENALTIES`.
        actor_id: the actor hit, or the approach id of the light run.
        position: ``(x, y, z)`` of the ego in the world frame [m].
        time: simulation time [s].
    """

    kind: str
    actor_id: int
    position: tuple[float, float, float]
    time: float

    def as_dict(self) -> dict:
        """Plain-dict form for ``info`` and JSON."""
        return asdict(self)


@dataclass
class RouteScore:
    """Running score of one route.

    Attributes:
        route_length: [m].
        progress: distance completed along the route [m].
        off_road_distance: distance driven with the ego's centre off the drivable area [m].
        infractions: everything recorded so far.
        completed: the route ended by completion.
    """

    route_length: float
    progress: float = 0.0
    off_road_distance: float = 0.0
    infractions: list[Infraction] = field(default_factory=list)
    completed: bool = False

    @property
    def route_completion(self) -> float:
        """R, in percent."""
        if self.completed:
            return 100.0
        return 100.0 * min(1.0, self.progress / self.route_length)

    @property
    def off_road_fraction(self) -> float:
        """Off-road distance as a fraction of the route length, at most 1."""
        return min(1.0, self.off_road_distance / self.route_length)

    @property
    def infraction_penalty(self) -> float:
        """P: product of penalty factors times ``1 - off_road_fraction``."""
        p = (
            float(np.prod([PENALTIES[i.kind] for i in self.infractions]))
            if self.infractions
            else 1.0
        )
        return p * (1.0 - self.off_road_fraction)

    @property
    def driving_score(self) -> float:
        """DS = R · P, in percent."""
        return self.route_completion * self.infraction_penalty

    def counts(self) -> dict[str, int]:
        """Number of infractions of each type."""
        return {k: sum(i.kind == k for i in self.infractions) for k in PENALTIES}

    def summary(self) -> dict:
        """The score as a plain dict."""
        return {
            "route_completion": self.route_completion,
            "infraction_penalty": self.infraction_penalty,
            "driving_score": self.driving_score,
            "off_road_fraction": self.off_road_fraction,
            "infractions": self.counts(),
        }


def suite_summary(scores: list[RouteScore] | list[dict]) -> dict[str, float]:
    """Leaderboard aggregates over routes: DS, RC, IS (means).

    ``scores`` are :class:`RouteScore` objects or their :meth:`RouteScore.summary` dicts.
    """
    rows = [s.summary() if isinstance(s, RouteScore) else s for s in scores]
    return {
        "driving_score": float(np.mean([r["driving_score"] for r in rows])),
        "route_completion": float(np.mean([r["route_completion"] for r in rows])),
        "infraction_score": float(np.mean([r["infraction_penalty"] for r in rows])),
    }


def route_timeout(route_length: float) -> float:
    """Simulated time [s] allowed for a route of ``route_length`` [m]."""
    return TIMEOUT_PER_METRE * route_length + TIMEOUT_SLACK


def step_rewards(gain: float, moved: float, off_road: bool, infractions: list) -> dict[str, float]:
    """The reward terms of one step.

    ``gain`` [m] of route progress, ``moved`` [m] driven (off the road when ``off_road``), and
    the step's ``infractions``.
    """
    rewards = {"progress": REWARD_PROGRESS * gain, "off_road": REWARD_OFF_ROAD * moved * off_road}
    for kind, weight in REWARD_INFRACTION.items():
        rewards[kind] = weight * sum(i.kind == kind for i in infractions)
    return rewards
