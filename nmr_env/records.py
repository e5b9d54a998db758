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


#: Instruction-set extensions that change how float kernels round (their widest wins).
_ISA_FLAGS = ("avx512f", "avx2", "avx", "sse4_2", "neon", "asimd")
#: The fields of :func:`machine` that decide float rounding, hence closed-loop trajectories.
ROUNDING_FIELDS = ("cpu_model", "isa", "python", "numpy", "torch")


def _cpu_info() -> tuple[str, str]:
    """``(model name, widest vector ISA)`` from ``/proc/cpuinfo`` (``platform``'s elsewhere)."""
    model, flags = "", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip().lower()
            if key in ("model name", "hardware", "cpu model") and not model:
                model = value.strip()
            elif key in ("flags", "features") and not flags:
                flags = set(value.split())
    except OSError:
        pass
    isa = next((f for f in _ISA_FLAGS if f in flags), "")
    return model or platform.processor() or platform.machine(), isa


def _version(package: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return ""


def machine() -> dict:
    """The machine a figure was measured on: processor, its vector ISA, cores, versions.

    Runs are bit-exact only on one machine (:data:`ROUNDING_FIELDS` equal) and thread count;
    elsewhere float rounding moves closed-loop trajectories.
    """
    model, isa = _cpu_info()
    return {
        "cpu": platform.processor() or platform.machine(),
        "cpu_model": model,
        "isa": isa,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": _version("torch"),
    }


def same_rounding(a: dict | None, b: dict | None) -> bool:
    """Whether two :func:`machine` records round floats alike (unknown counts as different)."""
    if not a or not b:
        return False
    return all(a.get(k) == b.get(k) for k in ROUNDING_FIELDS)
