"""``nmr perf collect``: the cost of recording and labelling, scaling, and reading speed.

On the same episodes (same plan: towns, seeds), it measures

* the bare environment: the expert driving with cameras, nothing recorded (one process);
* the collector with one worker: driving, labelling, PNG encoding, writing;
* the collector with two workers, in a fresh directory;
* the training reader: random frames decoded with their labels, on one core;
* with a learned driver, the on-policy collector with two workers (the learner drives, the
  expert labels each row with its counterfactual 2 s: :mod:`expert.onpolicy`).
"""

from __future__ import annotations

import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from expert.collect import CollectConfig, collect, drive_episode, make_plan
from expert.reader import FrameReader
from nmr_env.records import machine


def _read_rate(dataset: Path, reads: int) -> float:
    """Frames/s of :class:`~expert.reader.FrameReader` at ``reads`` random indices, one core."""
    import cv2

    cv2.setNumThreads(1)  # the reader's figure is per core
    reader = FrameReader(dataset)
    idx = np.random.default_rng(0).integers(0, len(reader), reads)
    t0 = time.perf_counter()
    for i in idx:
        reader[int(i)]
    return reads / (time.perf_counter() - t0)


def measure_collect(
    work_dir: Path,
    episodes: int = 8,
    route_length: float = 150.0,
    reads: int = 2000,
    driver: str = "expert",
    learner_factory=None,
    checkpoint_sha256: str = "",
) -> dict:
    """Run the measurements in ``work_dir`` (emptied first); returns the figures.

    With ``driver`` a learned agent (built by ``learner_factory``), the on-policy collector's
    rate with two workers is measured too (``onpolicy_steps_per_s_2_workers``).
    """
    if work_dir.exists():
        shutil.rmtree(work_dir)
    work_dir.mkdir(parents=True)
    cfg = CollectConfig(episodes=episodes, town_seeds="train", seed=123, route_length=route_length,
                        perturb_fraction=0.0, flat_fraction=0.0)  # fmt: skip
    steps, t0 = 0, time.perf_counter()
    for plan in make_plan(cfg):
        summary, _ = drive_episode(cfg, plan, record=False)
        steps += summary["steps"]
    env_rate = steps / (time.perf_counter() - t0)

    # Both collector runs use worker processes, so both pay the same start-up.
    one = collect(work_dir / "one-v0", cfg, workers=1, progress=False, pool=True)
    two = collect(work_dir / "two-v0", cfg, workers=2, progress=False, pool=True)
    data = work_dir / "one-v0" / "data"
    size = sum(p.stat().st_size for p in data.rglob("part-0.arrow"))
    read_rate = _read_rate(work_dir / "one-v0", reads)
    onpolicy = {}
    if driver != "expert":
        on_cfg = replace(cfg, driver=driver, checkpoint_sha256=checkpoint_sha256)
        run = collect(work_dir / "onpolicy-v0", on_cfg, workers=2, progress=False, pool=True,
                      learner_factory=learner_factory)  # fmt: skip
        onpolicy = {"driver": driver, "onpolicy_steps_per_s_2_workers": run["frames_per_s"],
                    "onpolicy_frames": run["frames_recorded"]}  # fmt: skip
    return {
        **onpolicy,
        "env_steps_per_s": env_rate,
        "collect_steps_per_s_1_worker": one["frames_per_s"],
        "collect_steps_per_s_2_workers": two["frames_per_s"],
        "collect_vs_env_ratio": one["frames_per_s"] / env_rate,
        "scaling_2_workers": two["frames_per_s"] / one["frames_per_s"],
        "kb_per_frame": size / 1024 / one["frames_recorded"],
        "reader_frames_per_s": read_rate,
        "frames": one["frames_recorded"],
        "episodes": episodes,
        "route_length": route_length,
        "machine": machine(),
    }
