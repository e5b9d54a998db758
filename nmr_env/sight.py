"""Sight distance over crests and stopping distance on grades, along a route's vertical profile.

Sight distance (the AASHTO notion): from an eye :data:`EYE_HEIGHT` above the road, the distance
along the road to the nearest point where an object :data:`OBJECT_HEIGHT` tall on the road is
hidden by the road surface between. It is computed on the route's vertical profile
``h(s)`` (arc length ``s`` along the route [m], height [m]), so it is the crest's limit; bends,
buildings and vehicles do not enter. For a crest of grade break ``A`` [%] and vertical-curve
length ``L`` [m] the closed form is, with ``c = 200 (√h1 + √h2)²``::

    S = sqrt(L c / A)          if S <= L
    S = (L + c / A) / 2        if S > L

Stopping distance: a reaction time at constant speed, then braking at :data:`SIGHT_DECEL` less
the gravity a descent adds along the road (``g sin θ``; a 30 % descent takes 2.8 m/s²).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nmr_env.camera import RIG_MOUNT
from nmr_env.dynamics import GRAVITY

#: [m] eye height of the sight distance: the camera rig's optical centre above the road.
EYE_HEIGHT = RIG_MOUNT[2]
#: [m] height of the object that must be seen (AASHTO's 0.6 m: a tail light, a child's head).
OBJECT_HEIGHT = 0.6
#: [s] from the object coming into view to the brakes acting.
REACTION_TIME = 1.0
#: [m/s²] the firm braking a stop for a seen object uses on the level.
SIGHT_DECEL = 5.0
#: [m/s²] the least braking left on a descent: the stopping distance stays finite.
MIN_DECEL = 0.5
#: [m] how far ahead sight is looked for: beyond it the road counts as open.
SIGHT_RANGE = 120.0


def sight_distance(
    s: np.ndarray,
    h: np.ndarray,
    at: float,
    eye_height: float = EYE_HEIGHT,
    object_height: float = OBJECT_HEIGHT,
    max_range: float = SIGHT_RANGE,
) -> float:
    """Sight distance [m] from arc length ``at`` [m] along the profile ``(s, h)`` [m].

    The object at profile point ``j`` is visible when its top lies on or above the line from the
    eye to every road point between: ``(h_j + object_height − h_eye) / d_j >= max_k<j slope_k``.
    Returns the distance to the first hidden object point, ``max_range`` if none is hidden.
    """
    s = np.asarray(s, float)
    h = np.asarray(h, float)
    eye = float(np.interp(at, s, h)) + eye_height
    lo = int(np.searchsorted(s, at, side="right"))
    hi = int(np.searchsorted(s, at + max_range, side="right"))
    d = s[lo:hi] - at
    keep = d > 1e-6
    d, hh = d[keep], h[lo:hi][keep]
    if d.size == 0:
        return max_range
    ground = (hh - eye) / d
    blocking = np.maximum.accumulate(np.concatenate([[-np.inf], ground[:-1]]))
    hidden = (hh + object_height - eye) / d < blocking
    return float(d[np.argmax(hidden)]) if hidden.any() else max_range


def braking_decel(grade: float, decel: float = SIGHT_DECEL) -> float:
    """Deceleration [m/s²] a stop gets on a road of ``grade`` [m/m] (negative descends)."""
    return max(decel + GRAVITY * math.sin(math.atan(grade)), MIN_DECEL)


def stopping_distance(speed: float, grade: float, reaction: float = REACTION_TIME) -> float:
    """Distance [m] to stop from ``speed`` [m/s] on ``grade`` [m/m]: reaction, then braking."""
    v = max(speed, 0.0)
    return v * reaction + v * v / (2 * braking_decel(grade))


def sight_speed(distance: float, grade: float, reaction: float = REACTION_TIME) -> float:
    """The highest speed [m/s] whose :func:`stopping_distance` on ``grade`` is ``distance`` [m]."""
    a = braking_decel(grade)
    return a * (-reaction + math.sqrt(reaction**2 + 2 * max(distance, 0.0) / a))


def crest_speed_limit(
    s: np.ndarray,
    h: np.ndarray,
    grade: np.ndarray,
    at: float,
    preview: float,
    step: float,
    decel: float,
) -> float:
    """Highest speed [m/s] at arc length ``at`` [m] that keeps every stop ahead within sight.

    The profile is ``(s, h)`` [m] with ``grade`` [m/m] per point. From every eye point up to
    ``preview`` [m] ahead (``step`` [m] apart, each reachable with ``decel`` [m/s²] of
    braking) whose :func:`sight_distance` is short of :data:`SIGHT_RANGE`, the speed must allow
    a stop within that sight on the steepest descent inside it (:func:`sight_speed`): the car
    slows *before* a blind crest, not on it. ``inf`` where nothing hides the road; a profile
    that ends counts as open beyond its end.
    """
    best = math.inf
    for ahead in np.arange(0.0, preview + 1e-9, step):
        eye = at + ahead
        if eye >= s[-1]:
            break
        sight = sight_distance(s, h, eye)
        if sight >= SIGHT_RANGE:
            continue
        lo, hi = np.searchsorted(s, [eye, eye + sight])
        descent = float(grade[lo : max(hi, lo + 1)].min())
        v = sight_speed(sight, min(descent, 0.0))
        best = min(best, math.sqrt(v * v + 2 * decel * ahead))
    return best


def aashto_sight_distance(
    break_pct: float,
    curve_length: float,
    eye_height: float = EYE_HEIGHT,
    object_height: float = OBJECT_HEIGHT,
) -> float:
    """Closed-form sight distance [m] over a crest: grade break ``break_pct`` [%], length [m]."""
    c = 200 * (math.sqrt(eye_height) + math.sqrt(object_height)) ** 2
    short = math.sqrt(curve_length * c / break_pct)
    return short if short <= curve_length else (curve_length + c / break_pct) / 2


#: [1/m] a profile bends over (a crest) where its grade falls faster than this per metre.
CREST_CURVATURE = 0.002
#: [m/m] a crest's grade break is at least this (a 5 % climb into the level).
MIN_CREST_BREAK = 0.05
#: [m] from where the sight over a crest is checked: this far before the crest to its end.
CREST_APPROACH = 40.0


@dataclass(frozen=True)
class Crest:
    """A crest of a vertical profile and the sight over it.

    Attributes:
        start: arc length where the profile starts to bend over [m].
        length: the vertical curve's length [m].
        grade_in: grade before it [m/m]; grade_out: grade after it [m/m].
        sight: the least sight distance from the eye points approaching it [m].
        descent: the steepest grade within the sight distance beyond it [m/m] (<= 0 descends).
    """

    start: float
    length: float
    grade_in: float
    grade_out: float
    sight: float
    descent: float

    @property
    def grade_break(self) -> float:
        """``grade_in − grade_out`` [m/m]."""
        return self.grade_in - self.grade_out


def find_crests(s: np.ndarray, h: np.ndarray, min_break: float = MIN_CREST_BREAK) -> list[Crest]:
    """The crests of the profile ``(s, h)`` [m] (1 m apart) whose grade break is ``>= min_break``.

    A crest is a stretch where the grade falls by more than :data:`CREST_CURVATURE` per metre
    (stretches less than 3 m apart are one); its sight is the least :func:`sight_distance` from
    :data:`CREST_APPROACH` before it to its end. Crests within :data:`CREST_APPROACH` of the
    profile's end are left out (the road beyond them is not in the profile).
    """
    s = np.asarray(s, float)
    h = np.asarray(h, float)
    grade = np.diff(h) / np.maximum(np.diff(s), 1e-9)
    bend = np.diff(grade) / np.maximum(np.diff(s[:-1]), 1e-9) < -CREST_CURVATURE
    idx = np.flatnonzero(bend)
    crests: list[Crest] = []
    if idx.size == 0:
        return crests
    groups = np.split(idx, np.flatnonzero(np.diff(idx) > 3) + 1)
    for g in groups:
        i0, i1 = int(g[0]), min(int(g[-1]) + 2, len(grade) - 1)
        g_in = float(grade[max(i0 - 2, 0)])
        g_out = float(grade[min(i1 + 1, len(grade) - 1)])
        if g_in - g_out < min_break or s[i1] + CREST_APPROACH > s[-1]:
            continue  # too gentle, or too near the profile's end to see beyond
        eyes = np.arange(max(s[i0] - CREST_APPROACH, s[0]), s[i1], 1.0)
        sight = min((sight_distance(s, h, e) for e in eyes), default=SIGHT_RANGE)
        hi = int(np.searchsorted(s, s[i1] + sight))
        descent = float(grade[i1 : max(hi, i1 + 1)].min(initial=0.0))
        crests.append(Crest(float(s[i0]), float(s[i1] - s[i0]), g_in, g_out, sight, descent))
    return crests
