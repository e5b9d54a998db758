"""The NMR model and the planar-BEV baseline: config, encoder, attention field, surface, files.

Imports torch and numpy only (no simulator): ``import nmr_agent.model`` loads neither pybullet
nor highway-env.
"""

from nmr_agent.model.checkpoint import CheckpointError, load_checkpoint, model_from_checkpoint
from nmr_agent.model.config import MODELS, PRESETS, ModelConfig, preset
from nmr_agent.model.networks import NMRModel, PlanarModel, build_model

__all__ = [
    "MODELS",
    "PRESETS",
    "CheckpointError",
    "ModelConfig",
    "NMRModel",
    "PlanarModel",
    "build_model",
    "load_checkpoint",
    "model_from_checkpoint",
    "preset",
]
