"""``nmr relief``: the suites' road profiles and the sight over their crests.

For each suite, over the benchmark's own routes (:meth:`nmr_agent.evaluation.bench.Suite.specs`,
the same towns and episode seeds ``nmr bench`` drives):

* ``|θ(s + 25 m) − θ(s)|``, the road 25 m ahead against the road under the car
  (:func:`nmr_env.terrain.relative_inclination`), mean and 90th percentile over every route point;
* the median block grade (:func:`nmr_env.terrain.block_grade` of each road lane a route drives);
* every crest (:func:`nmr_env.sight.find_crests`): its grade break, vertical-curve length and
  sight distance to a 0.6 m object from the front camera's height, beside the stopping distance
  at the town's speed limit and at the cruise speed on the descent beyond it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmr_agent.evaluation.bench import Suite
from nmr_env.sight import Crest, find_crests, stopping_distance
from nmr_env.terrain import block_grade, grades_along, relative_inclination
from nmr_env.town import CRUISE_SPEED, SPEED_LIMIT

#: Grade-break bins [m/m] of the crest table.
BREAK_BINS = (0.05, 0.10, 0.20, 0.30, 1.0)


@dataclass
class SuiteProfile:
    """What :func:`suite_profile` measures on one suite's routes.

    Attributes:
        suite: the suite's name.
        routes: routes measured.
        rel_inclination: ``(P,)`` ``|θ(s + 25 m) − θ(s)|`` at every route point [rad].
        block_grades: ``(B,)`` grade of every road lane the routes drive [m/m].
        crests: every crest of the routes' profiles.
    """

    suite: str
    routes: int
    rel_inclination: np.ndarray
    block_grades: np.ndarray
    crests: list[Crest]

    def summary(self) -> dict[str, float]:
        """The suite's figures: degrees for inclinations, m/m for grades, m for distances."""
        rel = np.degrees(self.rel_inclination)
        sight = np.array([c.sight for c in self.crests])
        stop_limit = np.array([stopping_distance(SPEED_LIMIT, c.descent) for c in self.crests])
        stop_cruise = np.array([stopping_distance(CRUISE_SPEED, c.descent) for c in self.crests])
        n = max(len(self.crests), 1)
        return {
            "routes": self.routes,
            "mean_rel_inclination_deg": float(rel.mean()) if rel.size else 0.0,
            "p90_rel_inclination_deg": float(np.percentile(rel, 90)) if rel.size else 0.0,
            "median_block_grade": float(np.median(self.block_grades)),
            "crests": len(self.crests),
            "median_crest_sight_m": float(np.median(sight)) if sight.size else 0.0,
            "share_sight_below_stop_at_limit": float((sight < stop_limit).sum() / n),
            "share_sight_below_stop_at_cruise": float((sight < stop_cruise).sum() / n),
        }

    def crest_table(self) -> list[dict[str, float]]:
        """Crests binned by grade break (:data:`BREAK_BINS`): medians and shares per bin."""
        rows = []
        for lo, hi in zip(BREAK_BINS[:-1], BREAK_BINS[1:], strict=True):
            sel = [c for c in self.crests if lo <= c.grade_break < hi]
            if not sel:
                continue
            sight = np.array([c.sight for c in sel])
            limit = np.array([stopping_distance(SPEED_LIMIT, c.descent) for c in sel])
            cruise = np.array([stopping_distance(CRUISE_SPEED, c.descent) for c in sel])
            rows.append({
                "break_lo": lo, "break_hi": hi, "crests": len(sel),
                "curve_m": float(np.median([c.length for c in sel])),
                "descent": float(np.median([c.descent for c in sel])),
                "sight_m": float(np.median(sight)),
                "stop_limit_m": float(np.median(limit)),
                "stop_cruise_m": float(np.median(cruise)),
                "share_below_limit": float((sight < limit).mean()),
                "share_below_cruise": float((sight < cruise).mean()),
            })  # fmt: skip
        return rows


def suite_profile(name: str, routes: int, seed: int = 0) -> SuiteProfile:
    """Measure suite ``name``'s first ``routes`` routes of ``seed`` (state-only resets)."""
    import gymnasium as gym

    import nmr_env  # noqa: F401  (registers the ids)

    specs = Suite(name, routes=routes, seed=seed).specs()
    rel, blocks, crests = [], [], []
    env = None
    try:
        for spec in specs:
            if env is None:
                env = gym.make(
                    "NMR-Graded-v0", cameras=None, max_grade=spec.max_grade, flat=spec.flat,
                    relief=spec.relief, route_length=spec.route_length,
                )  # fmt: skip
            env.reset(seed=spec.seed, options={"town_seed": spec.town_seed})
            town, route = env.unwrapped.town, env.unwrapped.route
            h = np.asarray(town.terrain.height(route.points[:, 0], route.points[:, 1]))
            rel.append(relative_inclination(*grades_along(town.terrain, route.points)))
            blocks += [
                block_grade(town.terrain, town.lane(k).points)
                for k in route.lanes
                if k in town.road_of_lane
            ]
            crests += find_crests(route.s, h)
    finally:
        if env is not None:
            env.close()
    return SuiteProfile(name, len(specs), np.concatenate(rel), np.array(blocks), crests)
