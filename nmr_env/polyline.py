"""Scalar linear interpolation along a polyline, in Python floats.

Traffic and pedestrians ask for one actor's position at a time, tens of times a simulation step;
``np.interp`` on one value costs ~8 µs of array overhead. :func:`interp_at` is the same
arithmetic (``np.interp``'s ``slope · (x − xp[j]) + fp[j]``, clamped at both ends) on Python
lists, bit for bit, at a tenth of the cost.
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right


def interp_at(x: float, xs: list[float], *fs: list[float]) -> tuple[float, ...]:
    """``np.interp(x, xs, f)`` for each of ``fs``, with ``x`` a Python float.

    ``xs`` is non-decreasing; beyond either end the first or last value is returned.
    """
    if x < xs[0]:
        return tuple(f[0] for f in fs)
    j = bisect_right(xs, x) - 1
    if j >= len(xs) - 1 or xs[j] == x:
        return tuple(f[j] for f in fs)
    d, w = x - xs[j], xs[j + 1] - xs[j]
    return tuple((f[j + 1] - f[j]) / w * d + f[j] for f in fs)


def segment_index(x: float, xs: list[float]) -> int:
    """``clip(searchsorted(xs, x) − 1, 0, len(xs) − 2)``: the segment ``x`` lies on."""
    return min(max(bisect_left(xs, x) - 1, 0), len(xs) - 2)
