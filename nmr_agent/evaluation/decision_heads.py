"""The decision heads' offline figures: light state, stop-line distance, brake cause.

One frame gives one decision (:func:`decision_of`): the argmax light class and brake cause and
the stop-line distance [m] against the frame's labels. :func:`decision_metrics` turns the
frames' decisions into the figures ``nmr eval`` reports (also alone: ``--heads-only``).
"""

from __future__ import annotations

import numpy as np
import torch

from nmr_env.labels import BRAKE_CAUSES, LIGHT_CLASSES

#: One frame's decision: ``(light, light_true, distance, distance_true, cause, cause_true)``,
#: classes as indices of :data:`LIGHT_CLASSES` / :data:`~nmr_env.labels.BRAKE_CAUSES`, distances
#: from the front bumper to the stop line [m].
Decision = tuple[int, int, float, float, int, int]


def decision_of(d: dict[str, torch.Tensor], f: dict) -> Decision:
    """The decision of the heads' outputs ``d`` (batch of one) against the frame ``f``'s labels."""
    return (
        int(d["light_logits"][0].argmax()), int(f["light_state"]),
        float(d["light_distance"][0]), float(f["light_distance"]),
        int(d["brake_logits"][0].argmax()), int(f["brake_cause"]),
    )  # fmt: skip


def decision_metrics(decisions: list[Decision], bins: list[int], bin_names: list[str]) -> dict:
    """Light state, stop-line distance and brake cause over the frames' ``decisions``.

    Light-state accuracy, recall per class and the confusion (``light_confusion[true][pred]``
    frames, :data:`LIGHT_CLASSES` order); the stop-line distance error [m] over frames governed
    by a light, overall and per inclination bin (``bins``: each frame's bin index, ``bin_names``
    the key suffixes); brake precision / recall (any cause against none), each cause's recall
    (the frames it is the label of, predicted as it) and the cause accuracy.
    Empty without decisions.
    """
    if not decisions:
        return {}
    light, light_true, dist, dist_true, cause, cause_true = map(
        np.array, zip(*decisions, strict=True)
    )
    out = {"decision_frames": int(len(light)),
           "light_state_accuracy": float(np.mean(light == light_true))}  # fmt: skip
    for k, name in enumerate(LIGHT_CLASSES):
        sel = light_true == k
        out[f"light_state_recall_{name}"] = float(np.mean(light[sel] == k)) if sel.any() else None
    n = len(LIGHT_CLASSES)
    confusion = np.zeros((n, n), np.int64)
    np.add.at(confusion, (light_true, light), 1)
    out["light_confusion"] = confusion.tolist()
    governed = light_true > 0
    err = np.abs(dist - dist_true)
    out["light_distance_mae_m"] = float(np.mean(err[governed])) if governed.any() else None
    frame_bins = np.array(bins)
    for b, suffix in enumerate(bin_names):
        sel = governed & (frame_bins == b)
        out[f"light_distance_mae_m_{suffix}"] = float(np.mean(err[sel])) if sel.any() else None
    brake, brake_true = cause > 0, cause_true > 0
    tp = int(np.sum(brake & brake_true))
    out["brake_precision"] = float(tp / brake.sum()) if brake.any() else None
    out["brake_recall"] = float(tp / brake_true.sum()) if brake_true.any() else None
    for k, name in enumerate(BRAKE_CAUSES[1:], start=1):
        sel = cause_true == k
        out[f"brake_recall_{name}"] = float(np.mean(cause[sel] == k)) if sel.any() else None
    out["brake_cause_accuracy"] = float(np.mean(cause == cause_true))
    return out
