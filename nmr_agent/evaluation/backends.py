"""Where the benchmark's routes run: local worker processes, or Ray tasks across a cluster.

Both run the same route function on the same arguments and return its entries in the order of
the arguments, so a suite's results do not depend on the backend (on one machine they are
identical: each route is seeded by its spec).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

BACKENDS = ("processes", "ray")


def check_backend(backend: str) -> None:
    """``ValueError`` naming the valid backends."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: unknown {backend!r}; valid: {', '.join(BACKENDS)}")


def run_routes(
    route: Callable, args: list[tuple], workers: int, backend: str, done: Callable
) -> list[dict]:
    """``route(*a)`` for each ``a`` of ``args`` on ``backend``; the results in ``args``' order.

    ``processes``: one in this process when ``workers`` is 1 (single-threaded too, as a worker:
    the same rounding, and no oversubscription beside other jobs), else a spawn pool of
    ``workers`` single-threaded processes; ``ray``: :func:`_ray_routes`. ``done`` is called per
    route.
    """
    check_backend(backend)
    if backend == "ray":
        return _ray_routes(route, args, workers, done)
    if workers == 1:
        one_thread()
        out = []
        for a in args:
            out.append(route(*a))
            done()
        return out
    ctx = get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=one_thread) as pool:
        futures = [pool.submit(route, *a) for a in args]
        out = []
        for f in futures:
            out.append(f.result())
            done()
    return out


def _ray_routes(route: Callable, args: list[tuple], workers: int, done) -> list[dict]:
    """``route(*a)`` of each ``args`` tuple as a Ray task; the entries in ``args``' order.

    The tasks are :func:`expert.ray_backend.ray_tasks`'; ``done`` is called as each finishes.
    """
    from expert.ray_backend import ray_tasks

    out = {}
    for k, entry in ray_tasks(_ray_route, [(route, *a) for a in args], workers):
        out[k] = entry
        done()
    return [out[k] for k in range(len(args))]


def _ray_route(route: Callable, *args):
    one_thread()
    return route(*args)


def one_thread() -> None:
    """Worker processes are the parallelism: one torch/OpenMP thread each (no oversubscription)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
