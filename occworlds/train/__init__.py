"""Training: recipes, the two-stage engine, checkpoints, torchrun support."""

from .checkpoint import latest_checkpoint, load_checkpoint, recover, save_checkpoint
from .config import DataConfig, OptimConfig, TrainConfig, apply_overrides, load_recipe
from .distributed import EpochSampler, setup_distributed
from .engine import Trainer, TrainingError, TrainSummary
from .lock import RunLock

__all__ = [
    "DataConfig",
    "EpochSampler",
    "OptimConfig",
    "RunLock",
    "TrainConfig",
    "TrainSummary",
    "Trainer",
    "TrainingError",
    "apply_overrides",
    "latest_checkpoint",
    "load_checkpoint",
    "load_recipe",
    "recover",
    "save_checkpoint",
    "setup_distributed",
]
