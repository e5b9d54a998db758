"""Checkpoints: written atomically, loaded without running pickled code.

A checkpoint is a ``torch.save`` dict of tensors and plain values only, loaded with
``torch.load(weights_only=True)``, so a tampered file cannot execute anything; it names the
model kind, its :class:`~nmr_agent.model.config.ModelConfig`, the training options and the dataset's
fingerprint, and (for resuming) the optimizer, scheduler and RNG state.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path

import torch

from nmr_agent.model.config import MODELS, ModelConfig
from nmr_agent.model.networks import build_model

#: The shipped checkpoints (``nmr.pt``, ``planar.pt``); the README's *Reproduce* block makes them.
CHECKPOINT_DIR = Path(__file__).parents[1] / "checkpoints"
FORMAT = "nmr-checkpoint"
VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, tampered with or does not fit; names the file."""


def save_checkpoint(path: Path, payload: dict) -> None:
    """Write ``payload`` (plus the format tag) to ``path`` via a temporary file and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save({"format": FORMAT, "version": VERSION, **payload}, tmp)
    os.replace(tmp, path)


def default_checkpoint(kind: str) -> Path:
    """The shipped checkpoint of ``kind`` (``nmr`` or ``planar``)."""
    return CHECKPOINT_DIR / f"{kind}.pt"


def load_checkpoint(path: Path | str, kind: str | None = None) -> dict:
    """Read a checkpoint safely; ``kind`` (``nmr`` | ``planar``) must match if given."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, AttributeError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"{path}: not a loadable NMR checkpoint (corrupt, or holds code: {first})"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an NMR checkpoint (no {FORMAT!r} tag)")
    if ckpt.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {ckpt.get('version')}, need {VERSION}")
    if ckpt.get("model") not in MODELS:
        raise CheckpointError(f"{path}: unknown model {ckpt.get('model')!r}")
    if kind is not None and ckpt["model"] != kind:
        raise CheckpointError(f"{path}: holds a {ckpt['model']!r} model, expected {kind!r}")
    return ckpt


def model_from_checkpoint(
    path: Path | str, kind: str | None = None
) -> tuple[torch.nn.Module, dict]:
    """The model of a checkpoint (eval mode) and the checkpoint dict."""
    ckpt = load_checkpoint(path, kind)
    try:
        cfg = ModelConfig.from_dict(ckpt["config"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{path}: bad model config ({err})") from None
    model = build_model(ckpt["model"], cfg)
    try:
        model.load_state_dict(ckpt["state_dict"])
    except (KeyError, RuntimeError) as err:
        first = str(err).strip().splitlines()[0]
        raise CheckpointError(f"{path}: weights do not fit the config ({first})") from None
    return model.eval(), ckpt


def dataset_fingerprint(metadata: dict, episode_metadata: dict[int, dict]) -> str:
    """SHA-256 over a dataset's id and its episodes' checksums (order-independent of reads)."""
    h = hashlib.sha256(str(metadata.get("dataset_id")).encode())
    for k in sorted(episode_metadata):
        h.update(f"{k}:{episode_metadata[k].get('sha256')}".encode())
    return h.hexdigest()
