"""Street-grid terrain: the ``hills`` relief, steep blocks between tabled junctions.

Modelled on steep street grids (San Francisco's Filbert and 22nd Streets reach 31.5 %): every
junction has one height and is *tabled*, level within :data:`TABLE_MARGIN` past its junction
radius; every block climbs or descends at one constant grade between its two tables, joined to
them by parabolic vertical curves of :data:`CURVE_LENGTHS` (8–20 m). So every junction of a steep
street is a crest or a sag whose grade break is the block's grade.

Along a road from junction ``a`` to ``b`` (along-road coordinate ``u`` [m] from ``a``'s centre,
``D`` the road's length centre to centre, ``T`` the table half-length, ``c_a, c_b`` the curve
lengths)::

    dh/du = 0                                  u <= T             (a's table)
          = g (u - T) / c_a                    T < u <= T + c_a  (vertical curve)
          = g                                  ...                (the block)
          = g (D - T - u) / c_b                D - T - c_b < u    (vertical curve)
          = 0                                  u >= D - T         (b's table)

with ``g = (H_b - H_a) / (D - 2T - (c_a + c_b) / 2)``. The junction heights ``H`` follow a
hillside (a tilt across the grid's diagonal, so both street directions climb) with a hill top
and per-junction scatter, scaled so that the steepest block's grade is ``max_grade``.

Off the roads the ground blends the nearby road corridors (kerb to kerb plus sidewalks keep
their road's profile exactly) by inverse squared distance; the whole field is sampled on a
:data:`RASTER_STEP` grid and interpolated by a bicubic spline, so heights and gradients are
smooth. The field's gradient off the roads (between two streets of different heights) may
exceed ``max_grade``: the bound is on the lanes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import RectBivariateSpline
from scipy.spatial import cKDTree

#: [m] the table extends this far past the junction radius (beyond the stop line).
TABLE_MARGIN = 1.0
#: [m] range of the vertical curves' lengths between a table and its block (drawn per end).
CURVE_LENGTHS = (8.0, 20.0)
#: [m] grid step of the sampled field.
RASTER_STEP = 1.0
#: [m] the constant-grade part of a block is at least this long (curves are shortened to fit).
MIN_BLOCK = 10.0
#: Share of the grade budget the steepest block uses (a margin for the spline's interpolation).
GRADE_SAFETY = 0.99
# [m] squared-distance softening of the blend off the corridors.
BLEND_SOFTENING = 1.0


@dataclass(frozen=True)
class BlockProfile:
    """The vertical profile of one road, junction centre to junction centre.

    Attributes:
        junctions: ``(a, b)`` the road's junction ids.
        heights: ``(H_a, H_b)`` the two tables' heights [m].
        length: ``D``, centre to centre along the road [m].
        table: ``T``, the table half-length along the road [m].
        curves: ``(c_a, c_b)`` vertical-curve lengths [m].
    """

    junctions: tuple[str, str]
    heights: tuple[float, float]
    length: float
    table: float
    curves: tuple[float, float]

    @property
    def grade(self) -> float:
        """The block's constant grade [m/m], positive climbing from ``a`` to ``b``."""
        run = self.length - 2 * self.table - (self.curves[0] + self.curves[1]) / 2
        return (self.heights[1] - self.heights[0]) / run

    def height(self, u: np.ndarray) -> np.ndarray:
        """Height [m] at along-road coordinates ``u`` [m] from junction ``a``'s centre."""
        u = np.clip(np.asarray(u, float), 0.0, self.length)
        g, t, (ca, cb) = self.grade, self.table, self.curves
        d = self.length
        up = np.clip(u - t, 0.0, ca)
        rise = g * up**2 / (2 * ca)  # along the first curve
        rise += g * np.clip(u - t - ca, 0.0, d - 2 * t - ca)  # the block, level past it
        down = np.clip(u - (d - t - cb), 0.0, cb)
        rise -= g * down**2 / (2 * cb)  # the second curve gives back half its length's rise
        return self.heights[0] + rise

    def slope(self, u: np.ndarray) -> np.ndarray:
        """``dh/du`` [m/m] at along-road coordinates ``u`` [m]."""
        u = np.asarray(u, float)
        g, t, (ca, cb) = self.grade, self.table, self.curves
        d = self.length
        ramp_up = np.clip((u - t) / ca, 0.0, 1.0)
        ramp_down = np.clip((d - t - u) / cb, 0.0, 1.0)
        return g * np.minimum(ramp_up, ramp_down)


def junction_heights(
    rng: np.random.Generator, nodes: Mapping[str, np.ndarray], spacing: float
) -> dict[str, float]:
    """Unscaled junction heights [m] of a hillside: tilt, a hill top, per-junction scatter.

    The tilt runs across the grid's diagonal (±22.5°), so streets in both directions climb;
    the hill top (a Gaussian of a grid spacing's width) turns some streets over a summit; the
    scatter varies the blocks' grades.
    """
    names = list(nodes)
    pts = np.stack([nodes[n] for n in names])
    centred = pts - pts.mean(0)
    angle = np.pi / 4 + np.pi / 2 * rng.integers(4) + rng.uniform(-np.pi / 8, np.pi / 8)
    tilt = np.array([np.cos(angle), np.sin(angle)])
    top = centred[rng.integers(len(names))] + rng.uniform(-0.5, 0.5, 2) * spacing
    hill = np.exp(-np.sum((centred - top) ** 2, axis=1) / (2 * spacing**2))
    h = centred @ tilt + rng.uniform(0.3, 0.8) * spacing * hill
    h += rng.normal(0.0, 0.2 * spacing, len(names))
    return {n: float(v) for n, v in zip(names, h, strict=True)}


@dataclass(frozen=True)
class RoadAxis:
    """One road's axis for the terrain: plan samples and their along-road coordinates.

    Attributes:
        junctions: ``(a, b)`` junction ids.
        points: ``(M, 2)`` plan samples from ``a``'s centre along the road to ``b``'s [m].
        u: ``(M,)`` along-road coordinate of each sample [m].
    """

    junctions: tuple[str, str]
    points: np.ndarray
    u: np.ndarray


def road_axis(
    junctions: tuple[str, str], centres: tuple[np.ndarray, np.ndarray], centreline: np.ndarray
) -> RoadAxis:
    """The axis centre → centreline → centre of a road, sampled at most 0.5 m apart."""
    pts = np.concatenate([centres[0][None], centreline, centres[1][None]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    dense = np.arange(0.0, s[-1], 0.5)
    dense = np.append(dense, s[-1])
    xy = np.stack([np.interp(dense, s, pts[:, 0]), np.interp(dense, s, pts[:, 1])], axis=1)
    return RoadAxis(junctions, xy, dense)


class StreetTerrain:
    """The ``hills`` heightfield: tabled junctions, constant-grade blocks, vertical curves.

    Satisfies :class:`nmr_env.terrain.Heightfield`. Build with :meth:`generate`.

    Attributes:
        profiles: one :class:`BlockProfile` per road, in the town's road order.
        junction_height: junction id → table height [m].
    """

    def __init__(
        self,
        profiles: Sequence[BlockProfile],
        junction_height: Mapping[str, float],
        xs: np.ndarray,
        ys: np.ndarray,
        z: np.ndarray,
    ) -> None:
        self.profiles = tuple(profiles)
        self.junction_height = dict(junction_height)
        self._xs, self._ys, self._z = xs, ys, z
        self._spline = RectBivariateSpline(xs, ys, z, kx=3, ky=3, s=0)

    def __reduce__(self):
        return (StreetTerrain, (self.profiles, self.junction_height, self._xs, self._ys, self._z))

    @classmethod
    def generate(
        cls,
        rng: np.random.Generator,
        nodes: Mapping[str, np.ndarray],
        axes: Sequence[RoadAxis],
        corridor: float,
        table: float,
        bounds: tuple[float, float, float, float],
        max_grade: float,
    ) -> StreetTerrain:
        """Draw a street terrain over the town's roads.

        Args:
            rng: source of randomness (the town's terrain stream).
            nodes: junction id → plan position [m].
            axes: each road's axis (:func:`road_axis`), in the town's road order.
            corridor: half-width kept at the road's profile across its axis (kerb plus
                sidewalk) [m].
            table: ``T``, the table half-length along each road from its junction's centre [m].
            bounds: ``(x_min, y_min, x_max, y_max)`` the region to sample [m].
            max_grade: the steepest block's grade [m/m] (> 0).
        """
        if max_grade <= 0:
            raise ValueError(f"max_grade must be > 0 for the hills relief, got {max_grade}")
        spacing = float(np.median([ax.u[-1] for ax in axes]))
        raw = junction_heights(rng, nodes, spacing)
        shapes = []
        for ax in axes:
            room = max((ax.u[-1] - 2 * table - MIN_BLOCK) / 2, 1.0)
            curves = tuple(float(min(c, room)) for c in rng.uniform(*CURVE_LENGTHS, 2))
            shapes.append((ax, curves))

        def profiles(h: Mapping[str, float]) -> list[BlockProfile]:
            return [
                BlockProfile(
                    ax.junctions, (h[ax.junctions[0]], h[ax.junctions[1]]), ax.u[-1], table, c
                )
                for ax, c in shapes
            ]

        steepest = max(abs(p.grade) for p in profiles(raw))
        scale = GRADE_SAFETY * max_grade / max(steepest, 1e-9)
        heights = {n: v * scale for n, v in raw.items()}
        base = min(heights.values())
        heights = {n: v - base for n, v in heights.items()}
        blocks = profiles(heights)
        xs, ys, z = _sample(blocks, axes, corridor, bounds)
        return cls(blocks, heights, xs, ys, z)

    @property
    def is_flat(self) -> bool:
        """Whether this is the plane ``h ≡ 0`` (never: a street terrain has grades)."""
        return False

    def _eval(self, x, y, *orders: tuple[int, int]) -> tuple[np.ndarray, ...]:
        """The spline's derivatives ``orders`` (``(dx, dy)`` each) at plan positions [m].

        Positions are broadcast and clipped to the sampled region once for all orders; beyond
        it the height is constant (its edge's) and the gradient 0.
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        shape = np.broadcast(x, y).shape
        xb = np.broadcast_to(x, shape).ravel()
        yb = np.broadcast_to(y, shape).ravel()
        xc = np.clip(xb, self._xs[0], self._xs[-1])
        yc = np.clip(yb, self._ys[0], self._ys[-1])
        inside = (xc == xb) & (yc == yb)
        out = []
        for dx, dy in orders:
            v = self._spline.ev(xc, yc, dx=dx, dy=dy)
            if dx or dy:
                v = np.where(inside, v, 0.0)
            out.append(v.reshape(shape))
        return tuple(out)

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Terrain height ``h(x, y)`` [m] at world plan positions [m] (broadcasting)."""
        return self._eval(x, y, (0, 0))[0]

    def gradient(
        self, x: np.ndarray | float, y: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(∂h/∂x, ∂h/∂y)`` [m/m] at world plan positions [m]."""
        hx, hy = self._eval(x, y, (1, 0), (0, 1))
        return hx, hy

    def height_and_gradient(
        self, x: np.ndarray | float, y: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, ∂h/∂x, ∂h/∂y)`` at world plan positions [m]."""
        h, hx, hy = self._eval(x, y, (0, 0), (1, 0), (0, 1))
        return h, hx, hy

    def max_grade_on(self, bounds: tuple[float, float, float, float]) -> float:
        """Largest ``|∇h|`` [m/m] on a 2 m grid over ``bounds`` (off-road ground included)."""
        x0, y0, x1, y1 = bounds
        gx, gy = np.meshgrid(np.arange(x0, x1 + 2.0, 2.0), np.arange(y0, y1 + 2.0, 2.0))
        hx, hy = self.gradient(gx, gy)
        return float(np.sqrt(hx**2 + hy**2).max())

    @property
    def block_grades(self) -> np.ndarray:
        """``(R,)`` each road's constant grade [m/m], signed from its first junction."""
        return np.array([p.grade for p in self.profiles])


def _sample(
    blocks: Sequence[BlockProfile],
    axes: Sequence[RoadAxis],
    corridor: float,
    bounds: tuple[float, float, float, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The field on a :data:`RASTER_STEP` grid: each corridor at its road's profile, blended off.

    Returns ``(xs, ys, z)`` with ``z[i, j]`` the height at ``(xs[i], ys[j])`` [m].
    """
    x0, y0, x1, y1 = bounds
    xs = np.arange(x0 - 2 * RASTER_STEP, x1 + 3 * RASTER_STEP, RASTER_STEP)
    ys = np.arange(y0 - 2 * RASTER_STEP, y1 + 3 * RASTER_STEP, RASTER_STEP)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    num = np.zeros(len(grid))
    den = np.zeros(len(grid))
    for block, ax in zip(blocks, axes, strict=True):
        dist, u = _project(ax, grid)
        beyond = np.maximum(dist - corridor, 0.0)
        # 1 inside the corridor, against 1/17² at 4 m beyond another road's
        w = 1.0 / (beyond**2 + BLEND_SOFTENING) ** 2
        num += w * block.height(u)
        den += w
    return xs, ys, (num / den).reshape(gx.shape)


def _project(ax: RoadAxis, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance [m] from each plan point ``(N, 2)`` to the road's axis, and its ``u`` there [m].

    The nearest sample's two segments are both tried, so ``u`` varies continuously along the road.
    """
    _, idx = cKDTree(ax.points).query(pts)
    best_d = np.full(len(pts), np.inf)
    best_u = np.zeros(len(pts))
    last = len(ax.points) - 1
    for lo in (np.maximum(idx - 1, 0), np.minimum(idx, last - 1)):
        a, b = ax.points[lo], ax.points[lo + 1]
        seg = b - a
        t = np.clip(np.sum((pts - a) * seg, 1) / np.maximum(np.sum(seg * seg, 1), 1e-12), 0, 1)
        d = np.linalg.norm(a + t[:, None] * seg - pts, axis=1)
        u = ax.u[lo] + t * (ax.u[lo + 1] - ax.u[lo])
        better = d < best_d
        best_d = np.where(better, d, best_d)
        best_u = np.where(better, u, best_u)
    return best_d, best_u
