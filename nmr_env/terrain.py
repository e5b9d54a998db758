"""Smooth analytic terrain: the heightfield every road, actor and label sits on.

The height is a sum of a planar tilt (sustained grades) and a few long-wavelength cosine waves
(crests and sags)::

    h(x, y) = t · (x, y) + Σ_k a_k cos(κ_k · (x, y) + φ_k)      [m], world frame

The whole field is scaled so that ``max |∇h| <= max_grade`` over the town's extent. Because the
directional derivative along any lane is at most ``|∇h|``, this bounds the longitudinal grade of
every lane; the cross-slope is bounded by the same number (and is usually smaller, since the
gradient rarely points across a road at its maximum).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Wavelengths of the crest/sag waves [m]: long enough for a car to feel a sustained grade,
# short enough that a 300 m route meets several crests.
MIN_WAVELENGTH = 110.0
MAX_WAVELENGTH = 320.0
NUM_WAVES = 5
# Fraction of the grade budget the planar tilt may take (the rest goes to the waves).
TILT_SHARE = 0.35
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
    ) -> Terrain:
        """Draw a random graded terrain whose gradient stays within ``max_grade`` on ``bounds``.

        Args:
            rng: source of randomness.
            bounds: ``(x_min, y_min, x_max, y_max)`` of the region to bound [m].
            max_grade: largest allowed ``|∇h|`` [m/m]; 0 gives the flat plane.
        """
        if max_grade < 0:
            raise ValueError(f"max_grade must be >= 0, got {max_grade}")
        if max_grade == 0:
            return cls.flat()
        wavelengths = rng.uniform(MIN_WAVELENGTH, MAX_WAVELENGTH, NUM_WAVES)
        angles = rng.uniform(0.0, 2 * np.pi, NUM_WAVES)
        wavenumbers = 2 * np.pi / wavelengths
        wave_vectors = np.stack([np.cos(angles), np.sin(angles)], axis=1) * wavenumbers[:, None]
        # Equal slope contribution per wave: a_k |κ_k| ~ const, with a random spread.
        amplitudes = rng.uniform(0.5, 1.0, NUM_WAVES) / wavenumbers
        phases = rng.uniform(0.0, 2 * np.pi, NUM_WAVES)
        tilt_angle = rng.uniform(0.0, 2 * np.pi)
        unit = cls(np.zeros(2), wave_vectors, amplitudes, phases)
        wave_peak = unit.max_grade_on(bounds)
        # Mix: the tilt carries TILT_SHARE of the budget, the waves the rest.
        tilt = TILT_SHARE * np.array([np.cos(tilt_angle), np.sin(tilt_angle)])
        mixed = cls(tilt, wave_vectors, amplitudes * (1 - TILT_SHARE) / wave_peak, phases)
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


def surface_frames(
    terrain: Terrain, xy: np.ndarray, yaw: np.ndarray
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
