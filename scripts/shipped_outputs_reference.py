"""Write the shipped checkpoints' reference outputs (``tests/agent/model/data``).

Runs the shipped ``nmr`` and ``planar`` files with one torch thread on fixed random inputs
(cameras, speed, target, query points and times) and stores the per-iteration logits, offsets
and path offsets, and NMR's Bézier control net. ``tests/agent/model/test_shipped.py`` recomputes
them and compares to a tolerance from each tensor's magnitude. Rerun it when the shipped files
change (``scripts/reproduce.sh``)::

    python scripts/shipped_outputs_reference.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from nmr_agent.model import model_from_checkpoint
from nmr_agent.model.checkpoint import default_checkpoint

OUT = Path(__file__).resolve().parents[1] / "tests/agent/model/data/shipped_outputs.npz"
KINDS = ("nmr", "planar")


def inputs(cameras: int = 4) -> tuple[torch.Tensor, ...]:
    """Fixed model inputs: cameras, speed, target, query points and their times.

    Images ``(1, cameras, 96, 128, 3)`` uint8, speed 5 m/s, a target point, 24 query points
    ``(x, y, z)`` in the ego frame [m] and their label-time indices.
    """
    rng = np.random.default_rng(0)
    images = torch.from_numpy(rng.integers(0, 256, (1, cameras, 96, 128, 3), dtype=np.uint8))
    speed = torch.tensor([[5.0]])
    target = torch.tensor([[20.0, 1.0, 0.5]])
    xy = rng.uniform([-8, -24], [40, 24], (24, 2))
    points = torch.tensor(np.c_[xy, rng.uniform(-1, 1, 24)], dtype=torch.float32)[None]
    t = torch.from_numpy(rng.integers(0, 5, (1, 24)))
    return images, speed, target, points, t


def outputs(kind: str) -> dict[str, np.ndarray]:
    """The shipped ``kind`` file's outputs on :func:`inputs`, one torch thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model, _ = model_from_checkpoint(default_checkpoint(kind), kind)
        with torch.no_grad():
            out = model(*inputs(model.cfg.images_per_frame))
    finally:
        torch.set_num_threads(threads)
    names = ("logits", "offsets", "path_offsets") + (("ctrl",) if kind == "nmr" else ())
    return {name: out[name].numpy() for name in names}


def main() -> None:
    """Write :data:`OUT` (or the path given as the first argument)."""
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else OUT
    payload = {f"{kind}_{k}": v for kind in KINDS for k, v in outputs(kind).items()}
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, **payload)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
