"""Training: recipes, the two-stage engine, checkpoints, torchrun support."""

from .checkpoint import latest_checkpoint, load_checkpoint, recover, save_checkpoint
from .config import DataConfig, OptimConfig, TrainConfig, apply_overrides, load_recipe
from .distributed import EpochSampler, setup_distributed
from .engine import Trainer, TrainSummary
from .errors import TrainingError
from .recipes import Recipe, copy_recipes, recipe_path, shipped_recipes
from .run_folder import RunFolder, RunLockedError

__all__ = [
    "DataConfig",
    "EpochSampler",
    "OptimConfig",
    "Recipe",
    "RunFolder",
    "RunLockedError",
    "TrainConfig",
    "TrainSummary",
    "Trainer",
    "TrainingError",
    "apply_overrides",
    "copy_recipes",
    "latest_checkpoint",
    "load_checkpoint",
    "load_recipe",
    "recipe_path",
    "recover",
    "save_checkpoint",
    "setup_distributed",
    "shipped_recipes",
]
