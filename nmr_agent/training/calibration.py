"""``nmr calibrate``: per-class logit offsets of the decision rule, fitted on training frames.

Training samples the same number of query points per class (edge-aware or uniform,
:mod:`nmr_agent.training.sampling`), so the class head learns class frequencies unlike those of the
full grid that ``nmr eval`` and the planner read: ``argmax`` of its logits over-predicts the
rare classes (obstacles) and under-predicts road. Shifting the logits by one offset per class,
``argmax(logits + b)``, changes the decision rule, not the model.

:func:`fit_class_bias` picks ``b`` by coordinate ascent on the pooled mIoU (the metric of
``nmr eval``) over every cell of the region at every valid label time of ``frames`` frames of
the **training** split (``b_none = 0``; each other class in turn takes the best value of
:data:`BIAS_GRID` with the others fixed, until a sweep changes nothing). :func:`calibrate` writes a
copy of the checkpoint whose ``class_bias`` buffer holds ``b`` and whose ``calibration`` entry
says what it was fitted on, so eval, ``nmr drive`` and the benchmark all use the same rule.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from expert.reader import FrameReader
from nmr_agent.evaluation.offline import (
    encode_frame,
    finite_or_none,
    frame_picks,
    iou_from_counts,
    query_cells,
)
from nmr_agent.model.checkpoint import model_from_checkpoint, save_checkpoint
from nmr_agent.training.data import FrameAggregate
from nmr_env.labels import CLASSES

#: Offsets tried for each class [logit units]: −3 … 3 in steps of 0.125.
BIAS_GRID = np.round(np.arange(-24, 25) / 8, 3)
MAX_SWEEPS = 6


@torch.no_grad()
def collect_logits(
    model, reader: FrameReader | FrameAggregate, picks: np.ndarray, progress: bool = True
) -> tuple:
    """The model's raw logits (its ``class_bias`` left out) at every cell and valid label time.

    Returns ``logits`` ``(R, 96·96, M)`` float32 and ``labels`` ``(R, 96·96)`` uint8, one row
    per (frame, valid label time) of the frames ``picks`` of ``reader``.
    """
    from tqdm import tqdm

    bias = model.class_bias.clone()
    model.class_bias.zero_()
    logits, labels = [], []
    try:
        for i in tqdm(picks, desc="calibrate", disable=not progress):
            f = reader[int(i)]
            enc, target, pts = encode_frame(model, f)
            for t in range(model.cfg.horizon + 1):
                if f["label_valid"][t]:
                    out = query_cells(model, enc, target, pts, t)
                    logits.append(out["logits"].numpy())
                    labels.append(f["semantics"][t].ravel().astype(np.uint8))
    finally:
        model.class_bias.copy_(bias)
    return np.stack(logits), np.stack(labels)


def class_ious(pred: np.ndarray, labels: np.ndarray, classes: int) -> np.ndarray:
    """Pooled IoU per class of the predicted classes ``pred`` against ``labels`` (NaN: absent)."""
    confusion = np.bincount(
        labels.ravel().astype(np.int64) * classes + pred.ravel(), minlength=classes * classes
    ).reshape(classes, classes)
    return iou_from_counts(np.diag(confusion), confusion.sum(0), confusion.sum(1))


def fit_class_bias(logits: np.ndarray, labels: np.ndarray) -> dict:
    """Offsets ``b`` ``(M,)`` maximising the pooled mIoU of ``argmax(logits + b)``.

    Args:
        logits: ``(..., M)`` raw logits, ``M = len(CLASSES)``.
        labels: the matching true classes ``(...)``.

    Returns ``class_bias`` and the per-class IoU and mIoU (over the classes present) before
    (``b = 0``) and after.
    """
    m = logits.shape[-1]
    flat = logits.reshape(-1, m).astype(np.float32)
    y = labels.ravel().astype(np.int64)
    present = np.bincount(y, minlength=m) > 0

    def miou(pred: np.ndarray) -> tuple[float, np.ndarray]:
        iou = class_ious(pred, y, m)
        return float(np.mean(iou[present])), iou

    bias = np.zeros(m)
    best, before = miou(flat.argmax(-1))
    for _ in range(MAX_SWEEPS):
        changed = False
        for k in range(1, m):
            scores = _trial_mious(flat, y, bias, k, present)
            j = int(np.argmax(scores))
            if scores[j] > best + 1e-9:
                best, bias[k], changed = float(scores[j]), BIAS_GRID[j], True
        if not changed:
            break
    score, after = miou((flat + bias.astype(np.float32)).argmax(-1))
    return {
        "class_bias": bias.tolist(),
        "miou_before": float(np.mean(before[present])),
        "miou_after": score,
        "iou_before": {c: finite_or_none(v) for c, v in zip(CLASSES, before, strict=True)},
        "iou_after": {c: finite_or_none(v) for c, v in zip(CLASSES, after, strict=True)},
    }


def _trial_mious(
    flat: np.ndarray, y: np.ndarray, bias: np.ndarray, k: int, present: np.ndarray
) -> np.ndarray:
    """The mIoU of every offset of :data:`BIAS_GRID` for class ``k``, the others fixed.

    The best of the other classes (``rival``, class ``runner_up``) does not depend on ``b_k``: a
    cell is predicted ``k`` iff its margin ``logit_k − rival`` exceeds ``−b_k``. So one sort of
    the margins per (label, runner-up) pair counts the cells that move to column ``k`` of the
    confusion matrix for all trial offsets at once.
    """
    m = flat.shape[1]
    others = flat + bias.astype(np.float32)
    others[:, k] = -np.inf
    runner_up = others.argmax(-1)
    margin = flat[:, k] - others[np.arange(len(flat)), runner_up]
    pair = y * m + runner_up
    base = np.bincount(pair, minlength=m * m).reshape(m, m)  # k never predicted
    moved = np.zeros((len(BIAS_GRID), m, m))
    for p in np.flatnonzero(base.ravel()):
        above = np.sort(margin[pair == p])
        moved[:, p // m, p % m] = len(above) - np.searchsorted(above, -BIAS_GRID, side="right")
    confusion = base[None] - moved
    confusion[:, :, k] += moved.sum(-1)
    hits = np.diagonal(confusion, axis1=1, axis2=2)
    iou = iou_from_counts(hits, confusion.sum(1), confusion.sum(2))
    return np.mean(iou[:, present], axis=1)


def calibrate(
    ckpt: Path, data: Path | Sequence[Path], frames: int, out: Path, progress: bool = True
) -> dict:
    """Fit the offsets of ``ckpt`` on ``frames`` frames of ``data`` and write them to ``out``.

    ``data`` must be the dataset (or the aggregate, in order) the checkpoint was trained on
    (its fingerprint is checked): offsets fitted on the frames a checkpoint is evaluated on
    would flatter it.
    """
    model, meta = model_from_checkpoint(ckpt)
    reader = FrameAggregate(data)
    fingerprint = reader.fingerprint()
    names = ", ".join(map(str, [data] if isinstance(data, (str, Path)) else data))
    if meta.get("dataset_fingerprint") != fingerprint:
        raise ValueError(
            f"{names}: not the data {ckpt} was trained on; calibrate on its training data"
        )
    picks = frame_picks(len(reader), frames)
    logits, labels = collect_logits(model, reader, picks, progress)
    fit = fit_class_bias(logits, labels)
    payload = {k: v for k, v in meta.items() if k not in ("format", "version")}
    state = dict(payload["state_dict"])
    state["class_bias"] = torch.tensor(fit["class_bias"], dtype=torch.float32)
    payload["state_dict"] = state
    fit.update(
        {
            "data": names,
            "dataset_fingerprint": fingerprint,
            "frames": int(len(picks)),
            "label_times": int(len(labels)),
            "source": str(ckpt),
            "source_sha256": hashlib.sha256(Path(ckpt).read_bytes()).hexdigest(),
        }
    )
    payload["calibration"] = fit
    save_checkpoint(Path(out), payload)
    return fit
