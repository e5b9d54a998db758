"""The lifecycle of a collection's worker processes: one thread each, bound to the collector.

A worker dies with its parent (Linux ``PR_SET_PDEATHSIG``; elsewhere :func:`orphaned` is
checked before writing) and holds a shared lock on the dataset's :data:`WORKERS_LOCK`, so
that a rerun can tell (:func:`wait_for_strays`) whether a worker of an earlier run still lives;
one running collection holds :data:`RUN_LOCK` exclusively.
"""

from __future__ import annotations

import ctypes
import fcntl
import os
import signal
import time
from pathlib import Path

#: Lock file in the data directory: each live worker holds it shared, a starting run exclusive.
WORKERS_LOCK = ".workers.lock"
#: Lock file in the data directory that one running collection holds exclusively.
RUN_LOCK = ".collect.lock"
STRAY_TIMEOUT = 10.0  # [s] a starting run waits for an earlier run's workers to end
PR_SET_PDEATHSIG = 1  # prctl option: the signal a process gets when its parent dies
_PARENT: int | None = None  # the collector's pid, in a worker process
_WORKER_LOCKS: list = []  # a worker's open lock files (held until it exits)


def orphaned() -> bool:
    """Whether this worker's collector is gone (its parent is not the one it started under)."""
    return _PARENT is not None and os.getppid() != _PARENT


def worker_init(data_dir: str | None = None, parent: int | None = None) -> None:
    """Set up a worker process: one thread (the workers are the parallelism), bound to its parent.

    With ``parent`` (the collector's pid), the worker asks the kernel to kill it when the parent
    dies (Linux ``PR_SET_PDEATHSIG``; elsewhere the recorder checks :func:`orphaned` before
    writing), and holds a shared lock on the dataset's :data:`WORKERS_LOCK`, so that a rerun
    can tell (:func:`wait_for_strays`) whether any worker of an earlier run still lives.
    """
    import cv2

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cv2.setNumThreads(1)
    global _PARENT
    if parent is None:
        return
    _PARENT = parent
    die_with_parent()
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if data_dir is not None:
        _WORKER_LOCKS.append(lock(Path(data_dir) / WORKERS_LOCK, fcntl.LOCK_SH))


def die_with_parent() -> None:
    """Deliver SIGKILL to this process when its parent dies (Linux; a no-op elsewhere)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


def lock(path: Path, mode: int, blocking: bool = True):
    """An open file holding ``flock`` ``mode`` on ``path``; ``None`` if non-blocking and taken."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle = open(path, "a+")  # noqa: SIM115  (held for the process's or the run's life)
    try:
        fcntl.flock(handle, mode | (0 if blocking else fcntl.LOCK_NB))
    except BlockingIOError:
        handle.close()
        return None
    return handle


def wait_for_strays(data_dir: Path, timeout: float = STRAY_TIMEOUT) -> None:
    """Wait until no worker of an earlier run into ``data_dir`` lives.

    ``ValueError`` after ``timeout`` [s].
    """
    deadline = time.monotonic() + timeout
    while True:
        handle = lock(data_dir / WORKERS_LOCK, fcntl.LOCK_EX, blocking=False)
        if handle is not None:
            handle.close()
            return
        if time.monotonic() > deadline:
            raise ValueError(
                f"{data_dir}: worker processes of an earlier collection still run "
                f"(they hold {WORKERS_LOCK}); end them, then rerun"
            )
        time.sleep(0.1)
