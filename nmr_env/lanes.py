"""Lane geometry: a densely sampled centreline behind highway-env's lane interface.

Roads in NMR towns curve and junction connectors are cubic Hermite arcs, so every lane is one
class: :class:`SampledLane`, a highway-env :class:`~highway_env.road.lane.AbstractLane` whose
centreline is a polyline sampled every ``SAMPLE_STEP`` metres. ``position(s, r)`` and
``local_coordinates(p)`` are the usual pair (longitudinal ``s`` [m] along the centreline from its
start, lateral ``r`` [m] positive to the left), implemented with vectorised numpy so traffic and
scoring stay cheap.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env.road.lane import AbstractLane, LineType

from nmr_env.polyline import interp_at

# Spacing of centreline samples [m]; curvature radii in towns are >= 30 m, so chords of 1 m
# deviate from the arc by < 5 mm.
SAMPLE_STEP = 1.0


def resample_polyline(points: np.ndarray, step: float = SAMPLE_STEP) -> np.ndarray:
    """Resample an ``(M, 2)`` polyline [m] at (almost) uniform arc-length ``step`` [m]."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(np.ceil(s[-1] / step)) + 1)
    s_new = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(s_new, s, points[:, 0]), np.interp(s_new, s, points[:, 1])], 1)


def offset_polyline(points: np.ndarray, offset: float) -> np.ndarray:
    """Shift an ``(M, 2)`` polyline [m] by ``offset`` [m] along its left normal."""
    d = np.gradient(points, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    left = np.stack([-d[:, 1], d[:, 0]], axis=1)
    return points + offset * left


class SampledLane(AbstractLane):
    """A lane of fixed width along a sampled centreline.

    Args:
        points: ``(M, 2)`` centreline in the world plan [m], in the direction of travel.
        width: lane width [m].
        speed_limit: legal speed on the lane [m/s].
        line_types: highway-env line types of the (left, right) boundaries, for drawing.
    """

    def __init__(
        self,
        points: np.ndarray,
        width: float,
        speed_limit: float = 13.9,
        line_types: tuple[LineType, LineType] = (LineType.STRIPED, LineType.CONTINUOUS),
    ) -> None:
        self.points = resample_polyline(np.asarray(points, dtype=np.float64))
        d = np.diff(self.points, axis=0)
        seg = np.linalg.norm(d, axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self.s[-1])
        self._dir = d / seg[:, None]  # (M-1, 2) unit tangents of segments
        self._seg_len = seg
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        # Heading at samples: segment headings, with the last one repeated.
        self._heading = np.concatenate([heading, heading[-1:]])
        # Python copies for the scalar path (pose_at): no array overhead per call.
        self._s_list = self.s.tolist()
        self._x_list, self._y_list = self.points[:, 0].tolist(), self.points[:, 1].tolist()
        self._heading_list = self._heading.tolist()
        self.width = float(width)
        self.speed_limit = float(speed_limit)
        self.line_types = list(line_types)
        self.forbidden = False
        self.priority = 0

    def position(self, longitudinal: float, lateral: float) -> np.ndarray:
        """World plan position [m] of lane coordinates ``(s, r)`` [m]; extrapolates linearly."""
        p, yaw = self.pose(np.asarray(longitudinal, dtype=np.float64))
        return p + np.asarray(lateral) * np.array([-np.sin(yaw), np.cos(yaw)])

    def pose(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centreline points ``(..., 2)`` [m] and headings ``(...)`` [rad] at arc lengths ``s``."""
        s = np.asarray(s, dtype=np.float64)
        sc = np.clip(s, 0.0, self.length)
        x = np.interp(sc, self.s, self.points[:, 0])
        y = np.interp(sc, self.s, self.points[:, 1])
        yaw = np.interp(sc, self.s, self._heading)
        # Straight extrapolation beyond either end.
        extra = s - sc
        return np.stack([x + extra * np.cos(yaw), y + extra * np.sin(yaw)], -1), yaw

    def pose_at(self, s: float) -> tuple[float, float, float]:
        """:meth:`pose` at one arc length ``s`` [m]: ``(x, y, heading)`` [m, m, rad].

        The same linear interpolation as ``np.interp`` (and the same straight extrapolation),
        in Python floats: traffic asks for one vehicle's pose at a time, tens of times a step.
        """
        sc = min(max(float(s), 0.0), self.length)
        x, y, yaw = interp_at(sc, self._s_list, self._x_list, self._y_list, self._heading_list)
        extra = float(s) - sc
        if extra:
            x, y = x + extra * math.cos(yaw), y + extra * math.sin(yaw)
        return x, y, yaw

    def heading_at(self, longitudinal: float) -> float:
        """Heading of the centreline [rad] at ``s`` [m]."""
        sc = min(max(float(longitudinal), 0.0), self.length)
        return float(np.interp(sc, self.s, self._heading))

    def width_at(self, longitudinal: float) -> float:
        """Lane width [m] (constant)."""
        return self.width

    def local_coordinates(self, position: np.ndarray) -> tuple[float, float]:
        """Lane coordinates ``(s, r)`` [m] of a world plan position [m]."""
        s, r = self.project(np.asarray(position, dtype=np.float64)[None, :2])
        return float(s[0]), float(r[0])

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lane coordinates of ``(N, 2)`` positions [m]: nearest point on the centreline.

        Beyond either end the centreline is extended straight, so ``s`` may be negative or
        exceed :attr:`length`.
        """
        rel = xy[:, None, :] - self.points[None, :-1, :]  # (N, M-1, 2)
        t = np.einsum("nmk,mk->nm", rel, self._dir)
        tc = np.clip(t, 0.0, self._seg_len)
        foot = rel - tc[..., None] * self._dir
        dist2 = np.einsum("nmk,nmk->nm", foot, foot)
        j = np.argmin(dist2, axis=1)
        n = np.arange(len(xy))
        d = self._dir[j]
        along = t[n, j]
        first, last = j == 0, j == len(self._seg_len) - 1
        # Inside the polyline clip to the segment; at the ends allow extrapolation.
        along = np.where(first, np.minimum(along, self._seg_len[j]), along)
        along = np.where(last, np.maximum(along, 0.0), along)
        along = np.where(~first & ~last, tc[n, j], along)
        r = d[:, 0] * rel[n, j, 1] - d[:, 1] * rel[n, j, 0]
        return self.s[j] + along, r

    def to_config(self) -> dict:
        """Serialisable description of the lane (highway-env interface)."""
        return {
            "class_name": type(self).__name__,
            "config": {"points": self.points.tolist(), "width": self.width},
        }
