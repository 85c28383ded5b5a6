"""mtt_export: MT-Track in PyTorch, checkpoints, the reference tracker, and the ONNX exporter."""

from .checkpoint import CheckpointError, build_model, load_checkpoint, save_checkpoint
from .config import ModelConfig
from .model import MTTrack

__all__ = [
    "CheckpointError",
    "MTTrack",
    "ModelConfig",
    "build_model",
    "load_checkpoint",
    "save_checkpoint",
]
