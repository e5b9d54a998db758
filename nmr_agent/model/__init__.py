"""The NMR model and the planar-BEV baseline: config, encoder, attention field, surface, files.

Imports torch only when a model is built or loaded (``nmr_agent.model.config`` alone is plain
Python); neither pybullet nor highway-env is ever loaded by this package.
"""

from importlib import import_module
from typing import Any

_EXPORTS = {
    "MODELS": "config",
    "PRESETS": "config",
    "ModelConfig": "config",
    "preset": "config",
    "NMRModel": "networks",
    "PlanarModel": "networks",
    "build_model": "networks",
    "CheckpointError": "checkpoint",
    "default_checkpoint": "checkpoint",
    "load_checkpoint": "checkpoint",
    "model_from_checkpoint": "checkpoint",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(f"nmr_agent.model.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'nmr_agent.model' has no attribute {name!r}")
