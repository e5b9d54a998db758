"""How long the ego takes to cover a distance: the timing of stop lines, conflicts and events."""

from __future__ import annotations

import numpy as np

from nmr_env.town import CRUISE_SPEED

REACH_ACCEL = 1.5  # acceleration assumed when timing the way to a point [m/s²]
REACH_SPEED = CRUISE_SPEED  # top speed assumed when timing it [m/s]


def time_to_cover(distance: float, speed: float) -> float:
    """Time [s] to drive ``distance`` [m] from ``speed`` [m/s].

    The ego is assumed to accelerate at :data:`REACH_ACCEL` up to :data:`REACH_SPEED`.
    """
    v0 = min(max(speed, 0.0), REACH_SPEED)
    distance = max(distance, 0.0)
    ramp = (REACH_SPEED**2 - v0**2) / (2 * REACH_ACCEL)  # distance to reach REACH_SPEED [m]
    if distance <= ramp:
        return (np.sqrt(v0 * v0 + 2 * REACH_ACCEL * distance) - v0) / REACH_ACCEL
    return (REACH_SPEED - v0) / REACH_ACCEL + (distance - ramp) / REACH_SPEED
