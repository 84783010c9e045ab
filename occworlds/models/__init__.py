"""World models: a tokenizer and a forecaster composed by a named preset or a config."""

from . import presets  # registers the presets
from .baselines import CopyLast
from .factory import build_model, get_config, list_models, resolve_model_config
from .losses import plan_regression_loss, plan_step_loss, token_cross_entropy
from .world_model import Forecast, WorldModel, WorldModelConfig, WorldModelOutput, sample_tokens

__all__ = [
    "CopyLast",
    "Forecast",
    "WorldModel",
    "WorldModelConfig",
    "WorldModelOutput",
    "build_model",
    "get_config",
    "list_models",
    "plan_regression_loss",
    "plan_step_loss",
    "presets",
    "resolve_model_config",
    "sample_tokens",
    "token_cross_entropy",
]
