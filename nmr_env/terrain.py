"""Smooth analytic terrain: the heightfield every road, actor and label sits on.

The height is a sum of a planar tilt (sustained grades) and a few long-wavelength cosine waves
(crests and sags)::

    h(x, y) = t · (x, y) + Σ_k a_k cos(κ_k · (x, y) + φ_k)      [m], world frame

The whole field is scaled so that ``max |∇h| <= max_grade`` over the town's extent. Because the
directional derivative along any lane is at most ``|∇h|``, this bounds the longitudinal grade of
every lane; the cross-slope is bounded by the same number (and is usually smaller, since the
gradient rarely points across a road at its maximum).

Two reliefs (:data:`RELIEFS`) share the construction and differ in their waves:

* ``rolling`` (every town's default, training included): five waves of 110–320 m and a tilt that
  takes 35 % of the budget. On the Graded suite's routes the road 25 m ahead is inclined to the
  road under the car by 1.0° (median; 90th percentile 3.2°).
* ``crest``: two waves of 70–110 m and a small tilt, so that most of the budget goes into
  vertical curves: crests and sags (the Crest suite; never in training). Same grade bound, and
  the road 25 m ahead is inclined to the road under the car by 2.9° (median; 90th
  percentile 6.4°).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Relief:
    """The shape of a terrain's waves.

    Attributes:
        wavelengths: ``(min, max)`` of the uniformly drawn wavelengths [m].
        num_waves: number of cosine waves.
        tilt_share: fraction of the grade budget the planar tilt takes (the waves take the rest).
    """

    wavelengths: tuple[float, float]
    num_waves: int
    tilt_share: float


#: Relief name → wave shape. ``rolling``: waves long enough for a car to feel a sustained grade,
#: short enough that a 300 m route meets several crests. ``crest``: vertical curves.
RELIEFS: dict[str, Relief] = {
    "rolling": Relief((110.0, 320.0), num_waves=5, tilt_share=0.35),
    "crest": Relief((70.0, 110.0), num_waves=2, tilt_share=0.1),
}


#: Reliefs built on the town's street grid rather than from waves (:mod:`nmr_env.streets`):
#: ``hills``, steep blocks between tabled junctions.
STREET_RELIEFS = ("hills",)
#: Every relief a town, an env or a collection accepts.
RELIEF_NAMES = (*RELIEFS, *STREET_RELIEFS)


def check_relief(name: str) -> str:
    """``name`` if it is a relief (:data:`RELIEF_NAMES`); ``ValueError`` naming the valid ones."""
    if name not in RELIEF_NAMES:
        raise ValueError(f"unknown relief {name!r}; valid: {', '.join(RELIEF_NAMES)}")
    return name


def relief_shape(name: str) -> Relief:
    """The wave shape of wave relief ``name``; ``ValueError`` naming the valid reliefs."""
    check_relief(name)
    if name in STREET_RELIEFS:
        raise ValueError(f"relief {name!r} is built on a street grid (nmr_env.streets), not waves")
    return RELIEFS[name]


class Heightfield(Protocol):
    """A terrain ``h(x, y)`` [m] over the world plan: what roads, actors and labels sit on.

    :class:`Terrain` (wave reliefs) and :class:`nmr_env.streets.StreetTerrain` (``hills``)
    implement it.
    """

    @property
    def is_flat(self) -> bool:
        """Whether this is the plane ``h ≡ 0``."""
        ...

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Height [m] at world plan positions [m] (broadcasting)."""
        ...

    def gradient(
        self, x: np.ndarray | float, y: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(∂h/∂x, ∂h/∂y)`` [m/m] at world plan positions [m]."""
        ...

    def height_and_gradient(
        self, x: np.ndarray | float, y: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, ∂h/∂x, ∂h/∂y)`` at world plan positions [m]."""
        ...

    def max_grade_on(self, bounds: tuple[float, float, float, float]) -> float:
        """Largest ``|∇h|`` [m/m] over ``bounds = (x0, y0, x1, y1)`` [m]."""
        ...


#: Along-route window of :func:`profile_stats`'s grade change [m].
GRADE_CHANGE_WINDOW = 50.0
#: Look-ahead of :func:`profile_stats`'s relative inclination [m] (the middle of the BEV range).
INCLINATION_LOOKAHEAD = 25.0
# Grid step used to estimate max |∇h| when scaling [m]; the field varies over >= 110 m.
GRADE_GRID_STEP = 2.0
# Scale to 99 % of the budget so that the grid estimate of the maximum is a safe bound.
GRADE_SAFETY = 0.99


@dataclass(frozen=True)
class Terrain:
    """An analytic heightfield ``h(x, y)`` in the world frame.

    Attributes:
        tilt: ``(2,)`` constant gradient of the planar part [m/m].
        wave_vectors: ``(K, 2)`` wave vectors of the cosine terms [rad/m].
        amplitudes: ``(K,)`` wave amplitudes [m].
        phases: ``(K,)`` wave phases [rad].
    """

    tilt: np.ndarray
    wave_vectors: np.ndarray
    amplitudes: np.ndarray
    phases: np.ndarray

    @classmethod
    def flat(cls) -> Terrain:
        """The plane ``h ≡ 0``."""
        return cls(np.zeros(2), np.zeros((0, 2)), np.zeros(0), np.zeros(0))

    @classmethod
    def generate(
        cls,
        rng: np.random.Generator,
        bounds: tuple[float, float, float, float],
        max_grade: float,
        relief: str = "rolling",
    ) -> Terrain:
        """Draw a random graded terrain whose gradient stays within ``max_grade`` on ``bounds``.

        Args:
            rng: source of randomness.
            bounds: ``(x_min, y_min, x_max, y_max)`` of the region to bound [m].
            max_grade: largest allowed ``|∇h|`` [m/m]; 0 gives the flat plane.
            relief: the waves' shape, a key of :data:`RELIEFS`.
        """
        if max_grade < 0:
            raise ValueError(f"max_grade must be >= 0, got {max_grade}")
        shape = relief_shape(relief)
        if max_grade == 0:
            return cls.flat()
        n = shape.num_waves
        wavelengths = rng.uniform(*shape.wavelengths, n)
        angles = rng.uniform(0.0, 2 * np.pi, n)
        wavenumbers = 2 * np.pi / wavelengths
        wave_vectors = np.stack([np.cos(angles), np.sin(angles)], axis=1) * wavenumbers[:, None]
        # Equal slope contribution per wave: a_k |κ_k| ~ const, with a random spread.
        amplitudes = rng.uniform(0.5, 1.0, n) / wavenumbers
        phases = rng.uniform(0.0, 2 * np.pi, n)
        tilt_angle = rng.uniform(0.0, 2 * np.pi)
        unit = cls(np.zeros(2), wave_vectors, amplitudes, phases)
        wave_peak = unit.max_grade_on(bounds)
        # Mix: the tilt carries tilt_share of the budget, the waves the rest.
        tilt = shape.tilt_share * np.array([np.cos(tilt_angle), np.sin(tilt_angle)])
        amplitudes = amplitudes * (1 - shape.tilt_share) / wave_peak
        mixed = cls(tilt, wave_vectors, amplitudes, phases)
        scale = GRADE_SAFETY * max_grade / mixed.max_grade_on(bounds)
        return cls(mixed.tilt * scale, wave_vectors, mixed.amplitudes * scale, phases)

    @property
    def is_flat(self) -> bool:
        """Whether this is the plane ``h ≡ 0``."""
        return not np.any(self.tilt) and not np.any(self.amplitudes)

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Terrain height ``h(x, y)`` [m] at world plan positions [m] (broadcasting)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        h = self.tilt[0] * x + self.tilt[1] * y
        if self.amplitudes.size:
            arg = x[..., None] * self.wave_vectors[:, 0] + y[..., None] * self.wave_vectors[:, 1]
            h = h + np.cos(arg + self.phases) @ self.amplitudes
        return h

    def gradient(
        self, x: np.ndarray | float, y: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(∂h/∂x, ∂h/∂y)`` [m/m] at world plan positions [m]."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        hx = np.full(np.broadcast(x, y).shape, self.tilt[0])
        hy = np.full_like(hx, self.tilt[1])
        if self.amplitudes.size:
            arg = x[..., None] * self.wave_vectors[:, 0] + y[..., None] * self.wave_vectors[:, 1]
            s = -np.sin(arg + self.phases) * self.amplitudes
            hx = hx + s @ self.wave_vectors[:, 0]
            hy = hy + s @ self.wave_vectors[:, 1]
        return hx, hy

    def height_and_gradient(
        self, x: np.ndarray | float, y: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, ∂h/∂x, ∂h/∂y)`` at world plan positions [m], evaluating the waves once."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        h = self.tilt[0] * x + self.tilt[1] * y
        hx = np.full(h.shape, self.tilt[0])
        hy = np.full(h.shape, self.tilt[1])
        if self.amplitudes.size:
            arg = x[..., None] * self.wave_vectors[:, 0] + y[..., None] * self.wave_vectors[:, 1]
            arg += self.phases
            h = h + np.cos(arg) @ self.amplitudes
            s = -np.sin(arg) * self.amplitudes
            hx = hx + s @ self.wave_vectors[:, 0]
            hy = hy + s @ self.wave_vectors[:, 1]
        return h, hx, hy

    def max_grade_on(self, bounds: tuple[float, float, float, float]) -> float:
        """Largest ``|∇h|`` [m/m] on a dense grid over ``bounds = (x0, y0, x1, y1)`` [m]."""
        x0, y0, x1, y1 = bounds
        xs = np.arange(x0, x1 + GRADE_GRID_STEP, GRADE_GRID_STEP)
        ys = np.arange(y0, y1 + GRADE_GRID_STEP, GRADE_GRID_STEP)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        hx, hy = self.gradient(gx, gy)
        return float(np.sqrt(hx**2 + hy**2).max())


def profile_stats(
    terrain: Heightfield, points: np.ndarray, blocks: Sequence[np.ndarray] = ()
) -> dict[str, float]:
    """The vertical profile of a plan polyline on the terrain (a route's, 1 m apart).

    Args:
        terrain: the heightfield.
        points: ``(M, 2)`` plan polyline [m], world frame.
        blocks: plan polylines ``(K, 2)`` [m] of the blocks (road lanes, junction to junction)
            the polyline drives along; each gives one :func:`block_grade`.

    Returns:
        ``max_abs_grade``: the largest ``|dh/ds|`` along it [m/m]; ``max_grade_change``: the
        largest difference between two grades within :data:`GRADE_CHANGE_WINDOW` of each other
        along it [m/m] (0.10 is a crest or sag that turns a 5 % climb into a 5 % descent);
        ``mean_rel_inclination`` and ``p90_rel_inclination``: the mean and 90th percentile of
        ``|θ(s + d) − θ(s)|``, the road's inclination ``θ = atan(dh/ds)``
        :data:`INCLINATION_LOOKAHEAD` ahead against here [rad] (what a plane through the car
        gets wrong about the road ahead; 0 where the polyline is shorter);
        ``median_block_grade``: the median of the blocks' grades [m/m] (0 without blocks).
    """
    pts = np.asarray(points, float).reshape(-1, 2)
    grades = [block_grade(terrain, b) for b in blocks]
    out = {
        "max_abs_grade": 0.0,
        "max_grade_change": 0.0,
        "mean_rel_inclination": 0.0,
        "p90_rel_inclination": 0.0,
        "median_block_grade": float(np.median(grades)) if grades else 0.0,
    }
    if len(pts) < 2:
        return out
    s, grade = grades_along(terrain, pts)
    end = np.searchsorted(s, s + GRADE_CHANGE_WINDOW, side="right")
    change = max(float(np.ptp(grade[i:j])) for i, j in enumerate(end)) if len(grade) else 0.0
    rel = relative_inclination(s, grade)
    out["max_abs_grade"] = float(np.abs(grade).max(initial=0.0))
    out["max_grade_change"] = change
    if rel.size:
        out["mean_rel_inclination"] = float(rel.mean())
        out["p90_rel_inclination"] = float(np.percentile(rel, 90))
    return out


def grades_along(terrain: Heightfield, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length [m] of each segment's start and its grade ``dh/ds`` [m/m] along plan ``pts``.

    Segments of zero length are left out.
    """
    ds = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = ds > 1e-9
    grade = np.diff(terrain.height(pts[:, 0], pts[:, 1]))[keep] / ds[keep]
    s = np.concatenate([[0.0], np.cumsum(ds[keep])])[:-1]
    return s, grade


def relative_inclination(s: np.ndarray, grade: np.ndarray) -> np.ndarray:
    """``|θ(s + d) − θ(s)|`` [rad] at each point with one :data:`INCLINATION_LOOKAHEAD` ahead.

    Args:
        s: ``(M,)`` increasing arc lengths [m].
        grade: ``(M,)`` grades ``dh/ds`` there [m/m].
    """
    ahead = np.searchsorted(s, s + INCLINATION_LOOKAHEAD)
    has = ahead < len(s)
    theta = np.arctan(grade)
    return np.abs(theta[ahead[has]] - theta[has])


def block_grade(terrain: Heightfield, polyline: np.ndarray) -> float:
    """A block's grade [m/m]: the median ``|dh/ds|`` along its plan polyline ``(K, 2)`` [m].

    On a street grid (``hills``) this is the block's constant grade; on waves, its typical grade.
    """
    pts = np.asarray(polyline, float).reshape(-1, 2)
    if len(pts) < 2:
        return 0.0
    _, grade = grades_along(terrain, pts)
    return float(np.median(np.abs(grade))) if grade.size else 0.0


def surface_frames(
    terrain: Heightfield, xy: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Body frames of vehicles resting on the terrain.

    The body's Z axis is the terrain normal at the contact point, its X axis the heading ``yaw``
    projected onto the tangent plane (point-contact approximation).

    Args:
        terrain: the heightfield.
        xy: ``(N, 2)`` plan positions of the contact points [m].
        yaw: ``(N,)`` headings in the plan, counter-clockwise from world x [rad].

    Returns:
        ``(origins, rotations)``: ``(N, 3)`` contact points on the surface [m] and ``(N, 3, 3)``
        rotations whose columns are the body X (forward), Y (left), Z (up) axes in the world frame.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    z = terrain.height(xy[:, 0], xy[:, 1])
    hx, hy = terrain.gradient(xy[:, 0], xy[:, 1])
    normal = np.stack([-hx, -hy, np.ones_like(hx)], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    c, s = np.cos(yaw), np.sin(yaw)
    forward = np.stack([c, s, hx * c + hy * s], axis=1)
    forward -= np.sum(forward * normal, axis=1, keepdims=True) * normal
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    left = np.cross(normal, forward)
    origins = np.concatenate([xy, z[:, None]], axis=1)
    return origins, np.stack([forward, left, normal], axis=2)
