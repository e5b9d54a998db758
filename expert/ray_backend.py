"""The Ray backend of a collection (``nmr collect --backend ray``): episodes as Ray tasks.

``ray.init()`` joins the cluster of ``RAY_ADDRESS``, else starts a local one with ``workers``
CPUs; each task records one episode exactly as a local worker does, so ``out`` must be on a
filesystem every node sees.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Any

from expert.config import CollectConfig
from expert.recording import record_episode
from expert.workers import worker_init


def ray_tasks(fn: Callable, calls: list[tuple], workers: int) -> Iterator[tuple[int, Any]]:
    """Run ``fn(*c)`` for each ``c`` of ``calls`` as one-CPU Ray tasks: ``(index, result)``s.

    They are yielded as each task finishes. ``ray.init()`` joins the cluster of
    ``RAY_ADDRESS``, else starts a local one with ``workers`` CPUs (and shuts it down after);
    tasks still pending when the caller stops or fails are cancelled. ``fn`` must be a
    top-level function (Ray pickles it).
    """
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'nmr[ray]'") from None
    started = not ray.is_initialized()
    if started:
        address = os.environ.get("RAY_ADDRESS")
        kwargs = {} if address else {"num_cpus": workers}
        ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
    task = ray.remote(num_cpus=1)(fn)
    refs = [task.remote(*c) for c in calls]
    index = {ref: k for k, ref in enumerate(refs)}
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield index[done[0]], ray.get(done[0])
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def ray_episodes(
    cfg: CollectConfig, todo: list, data_dir: str, workers: int, factory=None
) -> Iterator[dict]:
    """Yield the summaries of the episode plans ``todo`` recorded as Ray tasks, as they finish."""
    calls = [(cfg, p, data_dir, factory) for p in todo]
    for _, summary in ray_tasks(_ray_record, calls, workers):
        yield summary


def _ray_record(cfg: CollectConfig, plan, data_dir: str, factory=None) -> dict:
    worker_init()
    return record_episode(cfg, plan, data_dir, factory)
