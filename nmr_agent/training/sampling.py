"""Query sampling for training: edge-aware (denser near class boundaries) or uniform per class.

For every class, ``K`` query points per frame are drawn at random label times. *Edge-aware*:
a share ``1 − coverage`` of them from that class's cells with weights ``exp(−d / edge_scale)``,
``d`` the distance [cells] to the nearest class boundary of that time's label grid (OpenCV's
distance transform), and the share ``coverage`` uniformly over the whole region so no part of
it goes unsampled. *Uniform*: all ``K`` uniformly over the class's cells. A class absent from
the frame is replaced by uniform points over the region. Cells are ``[ix, iy]`` as in
:mod:`nmr_env.labels`.
"""

from __future__ import annotations

import cv2
import numpy as np

from nmr_agent.training.config import SAMPLERS


def boundary_distance(grid: np.ndarray) -> np.ndarray:
    """Distance [cells] of every cell of a class grid ``(nx, ny)`` to the nearest boundary cell."""
    g = grid.astype(np.int16)
    edge = np.zeros(g.shape, bool)
    edge[1:, :] |= g[1:, :] != g[:-1, :]
    edge[:-1, :] |= g[:-1, :] != g[1:, :]
    edge[:, 1:] |= g[:, 1:] != g[:, :-1]
    edge[:, :-1] |= g[:, :-1] != g[:, 1:]
    if not edge.any():
        return np.full(g.shape, np.inf, np.float32)
    image = np.where(edge, 0, 255).astype(np.uint8)
    return cv2.distanceTransform(image, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def _draw(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` flat indices drawn with probability ∝ ``weights`` (with replacement)."""
    cdf = np.cumsum(weights, dtype=np.float64)
    return np.minimum(np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right"), len(cdf) - 1)


def sample_queries(
    semantics: np.ndarray,
    label_valid: np.ndarray,
    classes: int,
    per_class: int,
    rng: np.random.Generator,
    sampler: str = "edge",
    coverage: float = 0.25,
    edge_scale: float = 3.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Query cells of one frame: ``(ix, iy, t)``, each ``(classes · per_class,)`` int.

    Args:
        semantics: ``(1 + H_z, nx, ny)`` class grids.
        label_valid: ``(1 + H_z,)`` which label times exist.
        classes: M.
        per_class: K.
        rng: source of randomness.
        sampler: ``"edge"`` or ``"uniform"``.
        coverage: share of the K edge-aware points drawn uniformly over the region.
        edge_scale: decay length of the edge weights [cells].
    """
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
    times = np.nonzero(label_valid)[0]
    nx, ny = semantics.shape[1:]
    cells = nx * ny
    decay = {}  # per label time: exp(−d / edge_scale) of every cell, shared by the classes
    out_idx, out_t = [], []
    for k in range(classes):
        t_k = rng.choice(times, per_class)
        idx = np.empty(per_class, np.int64)
        n_cover = int(round(per_class * coverage)) if sampler == "edge" else 0
        idx[:n_cover] = rng.integers(0, cells, n_cover)
        for t in np.unique(t_k[n_cover:]):
            slots = n_cover + np.nonzero(t_k[n_cover:] == t)[0]
            support = np.flatnonzero(semantics[t].ravel() == k)  # the class's cells
            if not len(support):
                idx[slots] = rng.integers(0, cells, len(slots))
                continue
            w = np.ones(len(support))
            if sampler == "edge":
                if t not in decay:
                    decay[t] = np.exp(-boundary_distance(semantics[t]).ravel() / edge_scale)
                w = decay[t][support]
                if w.sum() <= 0:
                    w = np.ones(len(support))
            idx[slots] = support[_draw(w, len(slots), rng)]
        out_idx.append(idx)
        out_t.append(t_k)
    flat = np.concatenate(out_idx)
    return flat // ny, flat % ny, np.concatenate(out_t)
