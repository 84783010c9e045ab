"""World models: a tokenizer and a forecaster composed by a named preset or a config."""

from . import presets  # registers the presets
from .baselines import CopyLast
from .config import WORLD_MODEL_TYPE, WorldModelConfig
from .factory import build_model, from_pretrained, get_config, list_models, resolve_model_config, save_pretrained
from .losses import plan_regression_loss, plan_step_loss, token_cross_entropy
from .world_model import Forecast, Rollout, WorldModel, WorldModelOutput, sample_tokens

__all__ = [
    "WORLD_MODEL_TYPE",
    "CopyLast",
    "Forecast",
    "Rollout",
    "WorldModel",
    "WorldModelConfig",
    "WorldModelOutput",
    "build_model",
    "from_pretrained",
    "get_config",
    "list_models",
    "plan_regression_loss",
    "plan_step_loss",
    "presets",
    "resolve_model_config",
    "sample_tokens",
    "save_pretrained",
    "token_cross_entropy",
]
