"""Forecasters: from token and ego history, the next frame's tokens per scale (or latent) and ego motion per mode."""

from .base import Forecaster, ForecasterConfig, ForecastOutput, Guide
from .cascade import CascadeForecaster
from .latent import LatentForecaster
from .llama import LlamaForecaster
from .occworld import OccWorldForecaster

__all__ = [
    "CascadeForecaster",
    "ForecastOutput",
    "Forecaster",
    "ForecasterConfig",
    "Guide",
    "LatentForecaster",
    "LlamaForecaster",
    "OccWorldForecaster",
]
