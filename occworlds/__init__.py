"""occworlds: 3D occupancy world models for autonomous driving, from interchangeable parts.

>>> import occworlds
>>> occworlds.list_components("tokenizer")  # doctest: +SKIP
['dynamic-static-vqvae', 'residual-vqvae', 'vqvae', 'vqvae2']
"""

from . import forecasters, mixers, models, quantizers, tokenizers, zoo  # registers the built-in parts and services
from ._version import __version__
from .config import Config, ConfigError, build, load_config_file
from .contract import OCC3D_CLASS_NAMES, OCC3D_NUSCENES, OCC3D_PALETTE, OccupancySpec
from .hub import from_pretrained, save_pretrained
from .models import WorldModel, build_model, get_config, list_models
from .precision import exact_arithmetic
from .registry import (
    DuplicateComponentError,
    UnknownComponentError,
    list_components,
    plugin_failures,
    register,
)

__all__ = [
    "OCC3D_CLASS_NAMES",
    "OCC3D_NUSCENES",
    "OCC3D_PALETTE",
    "Config",
    "ConfigError",
    "DuplicateComponentError",
    "OccupancySpec",
    "UnknownComponentError",
    "WorldModel",
    "__version__",
    "build",
    "build_model",
    "exact_arithmetic",
    "forecasters",
    "from_pretrained",
    "get_config",
    "list_components",
    "list_models",
    "load_config_file",
    "mixers",
    "models",
    "plugin_failures",
    "quantizers",
    "register",
    "save_pretrained",
    "tokenizers",
    "zoo",
]
