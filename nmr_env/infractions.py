"""The infractions one env step detects: collisions (solid bodies) and red-light crossings.

As the CARLA Leaderboard's ``CollisionTest`` and ``RunningRedLightTest``: a contact with an
actor is one collision unless it repeats an earlier one (the same actor within
:data:`REPEAT_TIME`, or within :data:`REPEAT_DISTANCE` of an earlier collision's site); the
ego's front crossing a stop line on yellow or red is a red-light infraction.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np

from nmr_env.dynamics import EgoState
from nmr_env.scoring import Infraction
from nmr_env.town import Town

REPEAT_TIME = 5.0  # [s] a collision with the same actor within this time is the same one
REPEAT_DISTANCE = 3.0  # [m] a collision this close to an earlier one is the same one
LINE_REACH = 20.0  # [m] stop lines farther than this from the ego's front are not checked
LINE_ALIGNMENT = 0.3  # cos of the largest angle between the ego and an approach it can run


@dataclass
class CollisionMemory:
    """What makes a contact a new collision: when each actor was last hit, and where.

    Attributes:
        last_hit: ``(kind, actor id)`` → simulation time of its last contact [s].
        sites: the ego's positions ``(x, y)`` [m] at earlier collisions.
    """

    last_hit: dict[tuple[str, int], float] = field(default_factory=dict)
    sites: list[np.ndarray] = field(default_factory=list)

    def new(self, contacts: set[tuple[str, int]], here: np.ndarray, time: float) -> list:
        """The contacts at ``time`` [s] with the ego at ``here`` that are new collisions."""
        new = []
        for c in sorted(contacts):
            near_old = any(np.linalg.norm(here - q) <= REPEAT_DISTANCE for q in self.sites)
            same = c in self.last_hit and time - self.last_hit[c] < REPEAT_TIME
            self.last_hit[c] = time
            if not near_old and not same:
                new.append(c)
                self.sites.append(here)
        return new


def collision_label(kind: str, actor_id: int, vehicle_ids: Collection[int]) -> str:
    """``collision_static``, ``collision_vehicle`` or ``collision_pedestrian`` of a contact.

    ``vehicle_ids``: the ids of the episode's vehicles (traffic and event cars).
    """
    if kind == "static":
        return "collision_static"
    if actor_id in vehicle_ids:
        return "collision_vehicle"
    return "collision_pedestrian"


def red_light_crossings(
    town: Town,
    light_state: np.ndarray,
    before: EgoState,
    after: EgoState,
    half_length: float,
    where: tuple[float, float, float],
    time: float,
) -> list[Infraction]:
    """A red-light infraction for each stop line on yellow or red the ego's front crossed.

    ``before`` and ``after`` are the ego's states at the step's ends, ``half_length`` [m] its
    contact point to front bumper, ``where`` the infraction's recorded position [m].
    """
    p0 = np.array([before.x + half_length * np.cos(before.yaw),
                   before.y + half_length * np.sin(before.yaw)])  # fmt: skip
    p1 = np.array([after.x + half_length * np.cos(after.yaw),
                   after.y + half_length * np.sin(after.yaw)])  # fmt: skip
    out: list[Infraction] = []
    if np.allclose(p0, p1):
        return out
    for ap in town.approaches:
        if light_state[ap.approach_id] == 0:
            continue
        a, b = ap.stop_line
        if np.linalg.norm((a + b) / 2 - p1) > LINE_REACH:
            continue
        if np.cos(after.yaw - ap.heading) < LINE_ALIGNMENT:
            continue
        if segments_cross(p0, p1, a, b):
            out.append(Infraction("red_light", ap.approach_id, where, time))
    return out


def segments_cross(p0: np.ndarray, p1: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether segment ``p0 p1`` crosses segment ``a b`` (plan) [m]."""

    def orient(o, q, r):
        return (q[0] - o[0]) * (r[1] - o[1]) - (q[1] - o[1]) * (r[0] - o[0])

    d1, d2 = orient(a, b, p0), orient(a, b, p1)
    d3, d4 = orient(p0, p1, a), orient(p0, p1, b)
    return d1 * d2 < 0 and d3 * d4 < 0
