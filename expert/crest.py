"""The expert's blind-crest rule: never faster than it can stop within the sight distance.

Over a crest the road beyond is hidden, and so is whatever stands on it. A careful driver keeps
its stopping distance (:func:`nmr_env.sight.stopping_distance`, on the steepest descent it can
see ahead) within the sight distance to a 0.6 m object (:func:`nmr_env.sight.sight_distance`),
and slows *before* the crest, not on it: the rule is checked from eye points up to
:data:`PREVIEW` ahead, each reachable with :data:`CREST_DECEL` of braking. The sight distance is
a property of the crest's shape, which the cameras see as the road's horizon coming closer; the
rule reads no actor, so what the expert does here has its cause in the images.
"""

from __future__ import annotations

import numpy as np

from nmr_env.route import Route
from nmr_env.sight import crest_speed_limit
from nmr_env.terrain import Heightfield

PREVIEW = 40.0  # [m] eye points ahead of the ego where sight is checked
PREVIEW_STEP = 4.0  # [m] between those eye points
CREST_DECEL = 2.0  # [m/s²] comfortable braking ahead of a blind crest


class CrestSpeed:
    """The speed limit [m/s] from sight over crests along one route (its profile cached)."""

    def __init__(self) -> None:
        self._of: tuple[Route, Heightfield] | None = None
        self._h = np.zeros(0)
        self._grade = np.zeros(0)

    def _profile(self, route: Route, terrain: Heightfield) -> None:
        if self._of is not None and self._of[0] is route and self._of[1] is terrain:
            return
        self._of = (route, terrain)
        self._h = np.asarray(terrain.height(route.points[:, 0], route.points[:, 1]), float)
        ds = np.maximum(np.diff(route.s), 1e-9)
        self._grade = np.append(np.diff(self._h) / ds, 0.0)

    def limit(self, route: Route, terrain: Heightfield, progress: float) -> float:
        """Highest speed [m/s] at ``progress`` [m] that keeps every stop ahead within sight.

        ``inf`` where no crest limits the sight within :data:`nmr_env.sight.SIGHT_RANGE`.
        """
        self._profile(route, terrain)
        return crest_speed_limit(
            route.s, self._h, self._grade, progress, PREVIEW, PREVIEW_STEP, CREST_DECEL
        )
