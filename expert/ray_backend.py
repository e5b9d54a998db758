"""The Ray backend of a collection (``nmr collect --backend ray``): episodes as Ray tasks.

``ray.init()`` joins the cluster of ``RAY_ADDRESS``, else starts a local one with ``workers``
CPUs; each task records one episode exactly as a local worker does, so ``out`` must be on a
filesystem every node sees.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

from expert.config import CollectConfig
from expert.recording import record_episode
from expert.workers import worker_init


def ray_episodes(
    cfg: CollectConfig, todo: list, data_dir: str, workers: int, factory=None
) -> Iterator[dict]:
    """Yield the summaries of the episode plans ``todo`` recorded as Ray tasks, as they finish."""
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'nmr[ray]'") from None
    started = not ray.is_initialized()
    if started:
        address = os.environ.get("RAY_ADDRESS")
        kwargs = {} if address else {"num_cpus": workers}
        ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
    task = ray.remote(num_cpus=1)(_ray_record)
    pending = [task.remote(cfg, p, data_dir, factory) for p in todo]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def _ray_record(cfg: CollectConfig, plan, data_dir: str, factory=None) -> dict:
    worker_init()
    return record_episode(cfg, plan, data_dir, factory)
