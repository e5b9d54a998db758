"""Training samples: a frame of the dataset with its sampled queries and their targets.

One sample serves both models: the query points ``(X, Y, z)`` (a cell centre and its true
surface height), their time and class, the waypoint offsets in arc-length coordinates for NMR
(``s(w_t) − s(q)`` by quadrature on the true surface) and in ``(x, y)`` for the planar baseline,
and random ``(u, v)`` with their true arc lengths for the arc-length supervision. With a path
head, the path priors follow the sampled queries (class ignored, no waypoint offset) with their
offsets to the ``path`` label in the same two coordinates.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from expert.reader import FrameReader
from nmr_agent.driving.queries import path_queries
from nmr_agent.model.checkpoint import dataset_fingerprint
from nmr_agent.model.config import ModelConfig
from nmr_agent.training.config import QuerySampling
from nmr_agent.training.sampling import sample_queries
from nmr_env import bezier

ARC_POINTS = 64  # random (u, v) per frame for the arc-length supervision
IGNORE_CLASS = -100  # query class of the path priors: no class loss (cross-entropy's default)
DEFAULT_SAMPLING = QuerySampling()


class FrameAggregate:
    """The frames of several datasets one after the other (DAgger's aggregate), read by index.

    Args:
        roots: dataset directories (the expert's data, then the on-policy rounds).
        episodes: restrict to these episode ids (one dataset only).
    """

    def __init__(
        self, roots: Path | str | Sequence[Path | str], episodes: list[int] | None = None
    ) -> None:
        roots = [roots] if isinstance(roots, (str, Path)) else list(roots)
        if not roots:
            raise ValueError("an aggregate needs at least one dataset")
        if episodes is not None and len(roots) > 1:
            raise ValueError("episodes selects episodes of one dataset, not of an aggregate")
        self.readers = [FrameReader(r, episodes) for r in roots]
        self._starts = np.cumsum([0] + [len(r) for r in self.readers])

    def __len__(self) -> int:
        return int(self._starts[-1])

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        """Frame ``index``, as :meth:`expert.reader.FrameReader.__getitem__`."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame {index} of {len(self)}")
        k = int(np.searchsorted(self._starts, index, side="right")) - 1
        return self.readers[k][index - int(self._starts[k])]

    def fingerprint(self) -> str:
        """SHA-256 of the contents (:func:`dataset_fingerprint`; over each dataset, in order)."""
        prints = [dataset_fingerprint(r.metadata, r.episode_metadata) for r in self.readers]
        if len(prints) == 1:
            return prints[0]
        return hashlib.sha256(",".join(prints).encode()).hexdigest()


class TrainingFrames(torch.utils.data.Dataset):
    """Frames of a dataset, or of an aggregate of several (:class:`FrameAggregate`), with queries.

    Args:
        root: dataset directory, or a sequence of them (frame indices run through them in order).
        cfg: the model configuration (M, the heads).
        sampling: how the queries are drawn (sampler, K, coverage, edge scale).
        seed: base seed of the query sampling (with :meth:`set_epoch`, samples are reproducible).
        episodes: restrict to these episode ids (one dataset only).
    """

    def __init__(
        self,
        root: Path | str | Sequence[Path | str],
        cfg: ModelConfig,
        sampling: QuerySampling = DEFAULT_SAMPLING,
        seed: int = 0,
        episodes: list[int] | None = None,
    ) -> None:
        self.frames = FrameAggregate(root, episodes)
        self.reader = self.frames.readers[0]
        self.cfg = cfg
        self.sampling = sampling
        self.seed = seed
        self.epoch = 0
        cx, cy = bezier.cell_centres()
        self.cell_x, self.cell_y = cx.astype(np.float32), cy.astype(np.float32)

    def set_epoch(self, epoch: int) -> None:
        """Draw new queries for every frame in epoch ``epoch``."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.frames)

    def fingerprint(self) -> str:
        """The aggregate's :meth:`FrameAggregate.fingerprint`."""
        return self.frames.fingerprint()

    def frame(self, index: int) -> dict[str, np.ndarray]:
        """Frame ``index`` of the aggregate, without queries."""
        return self.frames[index]

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        f = self.frame(index)
        rng = np.random.default_rng([self.seed, self.epoch, index])
        cfg = self.cfg
        q = self.sampling
        ix, iy, t = sample_queries(f["semantics"], f["label_valid"], cfg.classes,
                                   q.queries_per_class, rng, q.sampler, q.coverage,
                                   q.edge_scale)  # fmt: skip
        points = np.stack([self.cell_x[ix, iy], self.cell_y[ix, iy], f["height"][ix, iy]], -1)
        ctrl = f["surface_ctrl"].astype(np.float64)
        query_class = f["semantics"][t, ix, iy].astype(np.int64)
        wp = f["waypoints"][np.clip(t - 1, 0, None)]  # (Q, 3) waypoint of each query's time
        mask = (t >= 1) & (f["label_valid"][t] > 0) & bool(f["clean_future"])
        n_path = 0
        if cfg.path_head:  # the path priors after the sampled queries, on the true surface
            prior = path_queries()[0].numpy().astype(np.float64)
            u_0, v_0 = bezier.xy_to_uv(prior[:, 0], prior[:, 1])
            prior[:, 2] = bezier.evaluate(ctrl, u_0, v_0)[:, 2]
            n_path = len(prior)
            points = np.concatenate([points, prior])
            t = np.concatenate([t, np.zeros(n_path, t.dtype)])
            query_class = np.concatenate([query_class, np.full(n_path, IGNORE_CLASS)])
            wp = np.concatenate([wp, np.zeros((n_path, 3), wp.dtype)])
            mask = np.concatenate([mask, np.zeros(n_path, bool)])
        path = f["path"].astype(np.float64)
        arc_uv = rng.random((ARC_POINTS, 2))
        su, sv = _arc_lengths(ctrl, points, f["waypoints"], path[:n_path], arc_uv)
        nq, nw = len(points), len(f["waypoints"])
        su_q, sv_q = su[:nq], sv[:nq]
        tw = nq + np.clip(t - 1, 0, None)  # each query's waypoint
        su_w, sv_w = su[tw], sv[tw]
        arc_s = np.stack([su[nq + nw + n_path :], sv[nq + nw + n_path :]], -1)
        extra = {}
        if cfg.path_head:
            sp = slice(nq + nw, nq + nw + n_path)
            extra = _path_targets(su[sp], sv[sp], su_q, sv_q, path, points, n_path)
        return {
            **(_decision_targets(f) if cfg.decision_heads else {}),
            **extra,
            "images": cfg.views(torch.from_numpy(f["images"])),
            "speed": torch.from_numpy(f["speed"]),
            "target_point": torch.from_numpy(f["target_point"]),
            "surface_ctrl": torch.from_numpy(f["surface_ctrl"]),
            "waypoints": torch.from_numpy(f["waypoints"]),
            "query_points": torch.from_numpy(points.astype(np.float32)),
            "query_t": torch.from_numpy(t.astype(np.int64)),
            "query_class": torch.from_numpy(query_class),
            "offset_mask": torch.from_numpy(mask),
            "offset_target_nmr": torch.from_numpy(
                np.stack([su_w - su_q, sv_w - sv_q], -1).astype(np.float32)
            ),
            "offset_target_planar": torch.from_numpy(
                (wp[:, :2] - points[:, :2]).astype(np.float32)
            ),
            "arc_uv": torch.from_numpy(arc_uv.astype(np.float32)),
            "arc_s": torch.from_numpy(arc_s.astype(np.float32)),
        }


def _arc_lengths(
    ctrl: np.ndarray, points: np.ndarray, waypoints: np.ndarray, path: np.ndarray, arc_uv
) -> tuple[np.ndarray, np.ndarray]:
    """Arc-length coordinates ``(s_u, s_v)`` [m] on ``ctrl``, in one quadrature.

    Of the query ``points``, the four ``waypoints``, the ``path`` points and the
    arc-supervision parameters ``arc_uv``, in that order.
    """
    u_q, v_q = bezier.xy_to_uv(points[:, 0].astype(np.float64), points[:, 1].astype(np.float64))
    w4 = waypoints.astype(np.float64)
    u_w, v_w = bezier.xy_to_uv(w4[:, 0], w4[:, 1])
    u_p, v_p = bezier.xy_to_uv(path[:, 0], path[:, 1])
    return bezier.arc_lengths(
        ctrl,
        np.concatenate([np.clip(u_q, 0, 1), np.clip(u_w, 0, 1), np.clip(u_p, 0, 1), arc_uv[:, 0]]),
        np.concatenate([np.clip(v_q, 0, 1), np.clip(v_w, 0, 1), np.clip(v_p, 0, 1), arc_uv[:, 1]]),
    )


def _path_targets(su_p, sv_p, su_q, sv_q, path, points, n_path) -> dict[str, torch.Tensor]:
    """The path head's targets in the last ``n_path`` query slots (the path priors).

    NMR's: the path points' arc-length coordinates ``su_p, sv_p`` minus their priors'
    (``su_q, sv_q`` of every query); planar's: plan offsets ``path − points``. The mask is off
    for recordings made before the ``path`` label (zeros).
    """
    nq = len(su_q)
    slots = slice(nq - n_path, nq)
    nmr_path = np.zeros((nq, 2))
    nmr_path[slots] = np.stack([su_p - su_q[slots], sv_p - sv_q[slots]], -1)
    planar_path = np.zeros((nq, 2))
    planar_path[slots] = path[:, :2] - points[slots, :2]
    path_mask = np.zeros(nq, bool)
    path_mask[slots] = bool(np.abs(path).max() > 0)  # recordings before it: zeros
    return {
        "path_target_nmr": torch.from_numpy(nmr_path.astype(np.float32)),
        "path_target_planar": torch.from_numpy(planar_path.astype(np.float32)),
        "path_mask": torch.from_numpy(path_mask),
    }


def _decision_targets(f: dict) -> dict[str, torch.Tensor]:
    """The decision heads' targets of frame ``f``: light state, stop-line distance, brake cause."""
    return {
        "light_state": torch.tensor(int(f["light_state"]), dtype=torch.long),
        "light_distance": torch.tensor(float(f["light_distance"]), dtype=torch.float32),
        "brake_cause": torch.tensor(int(f["brake_cause"]), dtype=torch.long),
    }


def model_inputs(batch: dict) -> tuple[torch.Tensor, ...]:
    """``(images, speed, target_point, query_points, query_t)`` of a collated batch."""
    return (
        batch["images"],
        batch["speed"],
        batch["target_point"],
        batch["query_points"],
        batch["query_t"],
    )
