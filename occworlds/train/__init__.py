"""Training: recipes, the two-stage engine, checkpoints, torchrun support."""

from .checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from .config import DataConfig, OptimConfig, TrainConfig, apply_overrides, load_recipe
from .distributed import EpochSampler, setup_distributed
from .engine import Trainer, TrainingError, TrainSummary

__all__ = [
    "DataConfig",
    "EpochSampler",
    "OptimConfig",
    "TrainConfig",
    "TrainSummary",
    "Trainer",
    "TrainingError",
    "apply_overrides",
    "latest_checkpoint",
    "load_checkpoint",
    "load_recipe",
    "save_checkpoint",
    "setup_distributed",
]
