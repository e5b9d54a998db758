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

    ``processes``: one in this process when ``workers`` is 1, else a spawn pool of ``workers``
    single-threaded processes; ``ray``: :func:`_ray_routes`. ``done`` is called per route.
    """
    check_backend(backend)
    if backend == "ray":
        return _ray_routes(route, args, workers, done)
    if workers == 1:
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

    ``ray.init()`` joins the cluster of ``RAY_ADDRESS``, else starts a local one with
    ``workers`` CPUs; ``done`` is called as each route finishes.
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
    task = ray.remote(num_cpus=1)(_ray_route)
    refs = [task.remote(route, *a) for a in args]
    try:
        pending, out = list(refs), {}
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            out[ready[0]] = ray.get(ready[0])
            done()
        return [out[r] for r in refs]
    except BaseException:
        for ref in refs:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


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
