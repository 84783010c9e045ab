"""Building models from presets and configs: ``build_model``, ``get_config``, ``list_models``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .._utils import deep_merge
from ..config import split_spec
from ..registry import component_entry, list_components
from .world_model import WorldModel, WorldModelConfig

__all__ = ["build_model", "get_config", "list_models", "resolve_model_config"]


def resolve_model_config(spec: str | Mapping[str, Any], **overrides: Any) -> dict[str, Any]:
    """The full config of a model: the preset named by ``type``, the spec's fields and `overrides`
    merged in that order, every default filled in and validated. Data only: nothing is built."""
    name, fields = split_spec("model", spec)
    preset = component_entry("model", name).obj()
    merged = deep_merge(deep_merge(preset, fields), overrides)
    config = WorldModelConfig.from_dict(merged, owner=f"model {name!r}")
    return {"type": name, **config.to_dict()}


def build_model(spec: str | Mapping[str, Any], *, pretrained: bool = False, **overrides: Any) -> WorldModel:
    """Build a world model from a preset name or a config dict, with overrides merged in.

    With ``pretrained=True`` `spec` is a preset or a zoo name, and the model comes with the zoo's
    weights for it, in eval mode (``occworlds zoo list``); `overrides` may then only change fields
    that leave the weights' shapes alone.

    >>> model = build_model("cascadeocc-tiny", tokenizer={"codebook_size": 128})
    >>> same = build_model(model.config)  # the identical architecture
    >>> trained = build_model("cascadeocc-tiny", pretrained=True)  # doctest: +SKIP
    """
    if pretrained:
        from ..hub import from_pretrained
        from ..zoo import default_zoo

        if not isinstance(spec, str):
            raise ValueError("build_model(..., pretrained=True) takes a preset or zoo name, not a config.")
        entry = default_zoo().default_for(spec)
        if entry.kind != "model":
            raise ValueError(f"{entry.name} holds a tokenizer: load it with occworlds.from_pretrained({entry.name!r}).")
        return from_pretrained(entry.name, **overrides)
    config = resolve_model_config(spec, **overrides)
    name = config.pop("type")
    return WorldModel(WorldModelConfig.from_dict(config, owner=f"model {name!r}"), name)


def get_config(name: str) -> dict[str, Any]:
    """The full resolved config of a registered preset."""
    return resolve_model_config(name)


def list_models(pattern: str = "*") -> list[str]:
    """Registered model presets matching the shell-style `pattern`, e.g. ``list_models("cascade*")``."""
    return list_components("model", pattern)
