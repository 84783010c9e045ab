"""occworlds: 3D occupancy world models for autonomous driving, from interchangeable parts.

>>> import occworlds
>>> occworlds.list_components("tokenizer")  # doctest: +SKIP
['dynamic-static-vqvae', 'residual-vqvae', 'vqvae', 'vqvae2']

``import occworlds`` alone loads nothing heavy (the command line's ``--help`` starts without torch);
the first public name used loads the library, every built-in family registered. Submodules are
ordinary packages: ``import occworlds.models`` registers every part a model can be built from.
"""

from __future__ import annotations

import importlib
from typing import Any

from ._version import __version__
from .errors import OccworldsError

__all__ = [
    "OCC3D_CLASS_NAMES",
    "OCC3D_NUSCENES",
    "OCC3D_PALETTE",
    "Config",
    "ConfigError",
    "DuplicateComponentError",
    "OccupancySpec",
    "OccworldsError",
    "UnknownComponentError",
    "WorldModel",
    "__version__",
    "build",
    "build_model",
    "exact_arithmetic",
    "forecasters",
    "from_pretrained",
    "get_config",
    "hub",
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
]

_SUBPACKAGES = ("forecasters", "hub", "mixers", "models", "quantizers", "tokenizers")  # in __all__, as modules


def _library() -> dict[str, Any]:
    """Every public name, from its module. The models import every built-in family (which registers it),
    so the subpackages are attributes too once they have run."""
    from .config import Config, ConfigError, build, load_config_file  # noqa: F401
    from .contract import OCC3D_CLASS_NAMES, OCC3D_NUSCENES, OCC3D_PALETTE, OccupancySpec  # noqa: F401
    from .models import WorldModel, build_model, from_pretrained, get_config, list_models, save_pretrained  # noqa: F401
    from .precision import exact_arithmetic  # noqa: F401
    from .registry import DuplicateComponentError, UnknownComponentError, list_components, plugin_failures, register  # noqa: F401

    return locals()


def __getattr__(name: str) -> Any:
    if name in __all__ and name not in _SUBPACKAGES:
        globals().update(_library())
        return globals()[name]
    try:  # a module: occworlds.registry, occworlds.models, ... (`from occworlds import models` inside the package)
        return importlib.import_module(f"{__name__}.{name}")
    except ModuleNotFoundError as error:
        if error.name != f"{__name__}.{name}":
            raise
    raise AttributeError(f"module 'occworlds' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
