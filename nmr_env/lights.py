"""Traffic lights: a fixed-time signal plan per junction, green -> yellow -> red.

Each signalised junction serves its approaches one at a time (protected phases), so vehicles
that obey the lights never meet inside the junction. An approach's cycle slot is
``GREEN + YELLOW + ALL_RED`` seconds long; the junction's cycle is ``slots × slot length`` with a
per-junction offset. States are a pure function of time, so the labeller can read the state of
any light at any future label time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from nmr_env.town import Town

if TYPE_CHECKING:
    from nmr_env.snapshot import LightSnapshot, WorldSnapshot

GREEN = 9.0  # [s]
YELLOW = 2.5  # [s]
ALL_RED = 1.5  # [s] clearance between two approaches' greens
SLOT = GREEN + YELLOW + ALL_RED

LIGHT_STATES = ("green", "yellow", "red")


@dataclass(frozen=True)
class SignalPlan:
    """Fixed-time plan of all lights of a town.

    Attributes:
        slots: per approach, its slot index in its junction's cycle.
        cycle: per approach, its junction's cycle length [s].
        offset: per approach, its junction's cycle offset [s].
    """

    slots: np.ndarray
    cycle: np.ndarray
    offset: np.ndarray

    @classmethod
    def for_town(cls, town: Town, rng: np.random.Generator) -> SignalPlan:
        """A plan with a random offset per junction."""
        per_junction: dict[str, list[int]] = {}
        for ap in town.approaches:
            per_junction.setdefault(ap.junction, []).append(ap.approach_id)
        n = len(town.approaches)
        slots, cycle, offset = np.zeros(n, int), np.zeros(n), np.zeros(n)
        for ids in per_junction.values():
            c = SLOT * len(ids)
            o = rng.uniform(0.0, c)
            for slot, aid in enumerate(sorted(ids, key=lambda a: town.approaches[a].slot)):
                slots[aid], cycle[aid], offset[aid] = slot, c, o
        return cls(slots, cycle, offset)

    def states(self, time: float) -> tuple[np.ndarray, np.ndarray]:
        """State index (0 green, 1 yellow, 2 red) and seconds to the next change, per approach."""
        tau = (time + self.offset) % self.cycle
        start = self.slots * SLOT
        within = (tau - start) % self.cycle  # time since this approach's green began
        state = np.where(within < GREEN, 0, np.where(within < GREEN + YELLOW, 1, 2))
        to_change = np.where(
            state == 0,
            GREEN - within,
            np.where(state == 1, GREEN + YELLOW - within, self.cycle - within),
        )
        return state, to_change


#: [m] a stop line this far behind the ego's front bumper still governs it (it stands on it).
LINE_BEHIND = 0.5


@dataclass(frozen=True)
class GoverningLight:
    """The light of the next stop line on the ego's route.

    Attributes:
        light: its snapshot (state, time to change, stop line).
        distance: route distance from the ego's front bumper to the stop line [m] (≥ −0.5).
    """

    light: LightSnapshot
    distance: float


def governing_light(snap: WorldSnapshot, horizon: float = np.inf) -> GoverningLight | None:
    """The light governing the ego's lane ahead, ``None`` if none.

    The first stop line on its route from :data:`LINE_BEHIND` behind its front bumper up to
    ``horizon`` [m] ahead.
    """
    from nmr_env.route import START_OFFSET

    front = snap.route_progress + snap.ego.size[0] / 2
    town = snap.town
    s = -START_OFFSET  # the route starts START_OFFSET metres into its first lane
    for key in snap.route.lanes:
        s += town.lane(key).length
        aid = town.approach_of_lane.get(key)
        if aid is None or s < front - LINE_BEHIND:
            continue
        if s - front > horizon:
            return None
        return GoverningLight(snap.lights[aid], s - front)
    return None
