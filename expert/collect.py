"""``nmr collect``: record expert episodes, label them, write them as a Minari dataset.

A collection is a deterministic *plan*: episode ``k`` gets a town seed from the chosen split, an
episode seed, flat or graded terrain and whether it is perturbed, all drawn from ``--seed``.
Worker processes record episodes of the plan (:mod:`expert.recording`; their lifecycle
:mod:`expert.workers`, or Ray tasks, :mod:`expert.ray_backend`); each episode is labelled after
it is recorded (the labels of t = 1..4 need its future) and written atomically
(:mod:`expert.dataset`). Rerunning the same command skips finished episodes, so an interrupted
collection resumes (:func:`prepare`). Perturbed episodes: :mod:`expert.perturb`.
"""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from expert import dataset as ds
from expert.config import CollectConfig
from expert.ray_backend import ray_episodes
from expert.recording import drive_episode, episode_env, record_episode
from expert.workers import RUN_LOCK, lock, wait_for_strays, worker_init

#: Fields of :class:`CollectConfig` added after the first datasets were collected.
#: Plan fields added after datasets were stored, with the value those datasets were recorded
#: with where it is not the field's default (a resumed old collection must say so).
ADDED_PLAN_FIELDS = {"signal_camera": False}
NEW_PLAN_FIELDS = (
    "driver", "beta", "checkpoint_sha256", "counterfactual", "relief", "hills_fraction",
    "hard_fraction",
)  # fmt: skip


@dataclass(frozen=True)
class EpisodePlan:
    """One planned episode."""

    episode_id: int
    town_seed: int
    seed: int
    flat: bool
    perturbed: bool
    hills: bool = False  # a Hills town (CollectConfig.hills_fraction), unless flat
    hard: bool = False  # in the hard protocol's world (CollectConfig.hard_fraction), if Hills

    def env_options(self, cfg: CollectConfig) -> dict:
        """The env's options of this episode (:meth:`CollectConfig.env_options`)."""
        return cfg.env_options(self.flat, self.hills, self.hard)


def make_plan(cfg: CollectConfig) -> list[EpisodePlan]:
    """The deterministic list of episodes of ``cfg``."""
    rng = np.random.default_rng(cfg.seed)
    towns = cfg.town_seed_list()
    picks = rng.choice(towns, cfg.episodes, replace=cfg.episodes > len(towns))
    seeds = rng.integers(0, 2**31 - 1, cfg.episodes)
    flat = rng.random(cfg.episodes) < cfg.flat_fraction
    perturbed = rng.random(cfg.episodes) < cfg.perturb_fraction
    hills = rng.random(cfg.episodes) < cfg.hills_fraction  # drawn after the others: older
    hard = rng.random(cfg.episodes) < cfg.hard_fraction  # plans stay as they were
    if cfg.on_policy:  # the learner's own errors are the perturbation
        perturbed[:] = False
    return [
        EpisodePlan(
            k,
            int(picks[k]),
            int(seeds[k]),
            bool(flat[k]),
            bool(perturbed[k]),
            bool(hills[k] and not flat[k]),
            bool(hard[k] and hills[k] and not flat[k]),
        )  # fmt: skip
        for k in range(cfg.episodes)
    ]


def dataset_id_of(out: Path) -> str:
    """Minari dataset id of a collection directory: its name, with ``-v0`` if it has no version."""
    import re

    name = out.name
    return name if re.fullmatch(r".+-v\d+", name) else f"{name}-v0"


def prepare(out: Path, cfg: CollectConfig) -> tuple[Path, list[EpisodePlan], dict[int, dict], Any]:
    """Create or reopen the dataset at ``out``; the data dir, the plan, finished episodes, a lock.

    Reopening checks that the stored plan is the one of ``cfg`` (a resumed collection must be
    the same collection), takes the dataset's :data:`RUN_LOCK` (the returned open file; closing
    it releases the lock), waits for stray workers of an earlier run to end and removes what
    killed writers left behind.
    """
    data_dir = out / "data"
    plan = make_plan(cfg)
    wanted = asdict(cfg)
    if (data_dir / ds.METADATA).is_file():
        stored = ds.read_metadata(data_dir).get("nmr", {}).get("plan")
        if isinstance(stored, dict):  # plans stored before a field existed hold its default
            defaults = {k: v for k, v in asdict(CollectConfig()).items() if k in NEW_PLAN_FIELDS}
            stored = {**defaults, **ADDED_PLAN_FIELDS, **stored}
        if stored != wanted:
            diff = sorted(k for k in wanted if stored is None or stored.get(k) != wanted[k])
            raise ValueError(
                f"{out} holds a collection with other options ({', '.join(diff) or 'format'}); "
                "rerun with the same options to resume, or choose another --out"
            )
    else:
        if out.exists() and any(out.iterdir()) and not data_dir.exists():
            raise ValueError(f"{out} exists and is not an NMR dataset; choose another --out")
        probe = episode_env(cfg, cfg.env_options(False, False))
        ds.create_metadata(data_dir, dataset_id_of(out), probe, wanted)
    run_lock = lock(data_dir / RUN_LOCK, fcntl.LOCK_EX, blocking=False)
    if run_lock is None:
        raise ValueError(f"{out}: another nmr collect is writing this dataset")
    try:
        wait_for_strays(data_dir)
    except ValueError:
        run_lock.close()
        raise
    ds.remove_temporaries(data_dir)
    done = ds.finished_episodes(data_dir)
    ds.refresh_metadata(data_dir)
    return data_dir, plan, done, run_lock


BACKENDS = ("processes", "ray")


def _recorded(
    cfg: CollectConfig,
    todo: list[EpisodePlan],
    data_dir: Path,
    workers: int,
    backend: str,
    pool: bool | None,
    factory=None,
) -> Iterator[dict]:
    """Record the episodes ``todo``; yield each one's summary as it finishes.

    On Ray (``backend="ray"``), in this process (one worker, no ``pool``), or in ``workers``
    spawned processes bound to this one (:func:`expert.workers.worker_init`).
    """
    if backend == "ray":
        yield from ray_episodes(cfg, todo, str(data_dir), workers, factory)
        return
    if workers == 1 and not pool:
        for p in todo:
            yield record_episode(cfg, p, str(data_dir), factory)
        return
    init = (str(data_dir), os.getpid())
    ctx = get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=worker_init, initargs=init
    ) as executor:
        pending = {executor.submit(record_episode, cfg, p, str(data_dir), factory) for p in todo}
        try:
            while pending:
                complete, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in complete:
                    yield f.result()
        except BaseException:
            for f in pending:
                f.cancel()
            raise


def collect(
    out: Path,
    cfg: CollectConfig,
    workers: int | None = None,
    progress: bool = True,
    backend: str = "processes",
    pool: bool | None = None,
    learner_factory=None,
) -> dict:
    """Run (or resume) the collection ``cfg`` into ``out``; returns a summary of this run.

    With a learned driver (``cfg.driver``), ``learner_factory(dt=…)`` builds it in each worker
    (a picklable callable, e.g. a ``functools.partial`` of ``nmr_agent``'s ``make_agent``).

    ``backend="processes"`` runs ``workers`` local processes; ``"ray"`` runs the same episode
    tasks on a Ray cluster (``ray.init()``: the cluster of ``RAY_ADDRESS``, else a local one with
    ``workers`` CPUs); ``out`` must then be on a filesystem every node sees. ``pool`` forces
    (or avoids) worker processes; by default one worker records in this process.
    """
    from tqdm import tqdm

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")

    data_dir, plan, done, run_lock = prepare(out, cfg)
    todo = [p for p in plan if p.episode_id not in done]
    workers = max(1, min(workers or os.cpu_count() or 1, max(len(todo), 1)))
    bar = tqdm(total=len(plan), initial=len(plan) - len(todo), desc="collect", unit="ep",
               disable=not progress)  # fmt: skip
    frames, summaries, t0 = 0, [], time.perf_counter()

    def finished(summary: dict) -> None:
        nonlocal frames
        frames += summary["frames"]
        summaries.append(summary)
        ds.refresh_metadata(data_dir)
        bar.update()
        bar.set_postfix(frames=frames, fps=f"{frames / (time.perf_counter() - t0):.1f}")

    try:
        for summary in _recorded(cfg, todo, data_dir, workers, backend, pool, learner_factory):
            finished(summary)
    finally:
        bar.close()
        ds.refresh_metadata(data_dir)
        run_lock.close()
    return _run_summary(out, cfg, plan, todo, summaries, frames, time.perf_counter() - t0, workers)


def _run_summary(out, cfg, plan, todo, summaries, frames, wall, workers) -> dict:
    """What one run of :func:`collect` did (``nmr collect --json``)."""
    return {
        "out": str(out),
        "episodes_planned": len(plan),
        "episodes_recorded": len(summaries),
        "episodes_skipped": len(plan) - len(todo),
        "frames_recorded": frames,
        "frames_per_s": frames / wall if wall > 0 else 0.0,
        "wall_s": wall,
        "workers": workers,
        "driver": cfg.driver,
        "driving_score": float(
            np.mean([s["score"]["driving_score"] for s in summaries]) if summaries else np.nan
        ),
    }


__all__ = [
    "BACKENDS", "CollectConfig", "EpisodePlan", "collect", "dataset_id_of",
    "drive_episode", "make_plan", "prepare",
]  # fmt: skip
