"""Writing what the project measures: JSON files written atomically, the machine they came from.

Shared by every package (dataset metadata, benchmark results, ``nmr perf`` figures), so it sits
at the bottom of the dependency order (env ← expert ← agent) and imports numpy only.
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

import numpy as np


def write_json_atomic(path: Path, payload: dict, indent: int = 2) -> None:
    """Write ``payload`` to ``path`` through a fsynced temporary file and an atomic rename.

    numpy scalars and arrays are written as numbers and lists; the parent directory is made.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=indent, default=_json_default)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def machine() -> dict:
    """The machine a figure was measured on: processor, cores, Python version."""
    return {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }
