"""The Intelligent Driver Model (Treiber, Hennecke and Helbing, 2000): one car-following law.

``a = a_max · (1 − (v / v0)^δ − (s* / s)²)`` with the desired gap
``s* = s0 + max(0, v T + v (v − v_l) / (2 √(a_max b)))``, for a bumper gap ``s`` [m] to a leader
at ``v_l`` [m/s]; on a free road (``s`` infinite) the last term vanishes. The background
traffic (:mod:`nmr_env.traffic`) and the expert (:mod:`expert.autopilot`, whose leaders are
vehicles, pedestrians and stop lines, each with its own standstill gap) drive by it with their
own :class:`IDMParams`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class IDMParams:
    """The parameters of the law.

    Attributes:
        accel: maximum acceleration ``a_max`` [m/s²].
        decel: comfortable deceleration ``b`` [m/s²].
        headway: desired time headway ``T`` [s].
        gap: standstill (jam) gap ``s0`` [m], unless a call names another.
        delta: acceleration exponent ``δ``.
        max_decel: behind a leader, the law's output is at least ``−max_decel`` [m/s²]
            (inf: unbounded; on a free road it is above ``−a_max`` unless ``v`` far exceeds
            ``v0``).
    """

    accel: float
    decel: float
    headway: float
    gap: float
    delta: float = 4.0
    max_decel: float = math.inf

    def __post_init__(self) -> None:
        for name in ("accel", "decel", "headway", "delta", "max_decel"):
            if not getattr(self, name) > 0:
                raise ValueError(f"IDM {name} must be > 0, got {getattr(self, name)}")
        if self.gap < 0:
            raise ValueError(f"IDM gap must be >= 0, got {self.gap}")


def idm_acceleration(
    p: IDMParams,
    speed: float,
    desired: float,
    gap: float = math.inf,
    leader_speed: float = 0.0,
    standstill: float | None = None,
) -> float:
    """Acceleration [m/s²] at ``speed`` [m/s] (free-road speed ``desired``) behind a leader.

    ``gap`` [m] is bumper to leader (inf: free road), ``leader_speed`` its speed [m/s] and
    ``standstill`` the standstill gap of this leader [m] (default ``p.gap``).
    """
    free = 1.0 - (max(speed, 0.0) / max(desired, 0.1)) ** p.delta
    if not math.isfinite(gap):
        return p.accel * free
    s0 = p.gap if standstill is None else standstill
    closing = speed - leader_speed
    s_star = s0 + max(0.0, speed * p.headway + speed * closing / (2 * math.sqrt(p.accel * p.decel)))
    return max(p.accel * (free - (s_star / max(gap, 0.1)) ** 2), -p.max_decel)
