"""Building models from presets, configs and zoo names: ``build_model``, ``get_config``, ``list_models``.

Names, as in timm: ``cascadeocc-tiny`` is a preset (an architecture), ``cascadeocc-tiny.synthetic`` a
zoo entry (that architecture with a weight tag), ``hf-hub:org/name[@revision]`` a Hub repository.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from .._utils import deep_merge
from ..config import split_spec
from ..hub import HUB_PREFIX, read_checkpoint, resolve
from ..registry import base_of, component_entry, list_components, lookup, provide, service
from .world_model import WORLD_MODEL_TYPE, WorldModel, WorldModelConfig

__all__ = ["build_model", "get_config", "list_models", "resolve_model_config"]

PARTS = ("tokenizer", "forecaster")  # the parts of a model config, each named by its registry kind


def resolve_model_config(spec: str | Mapping[str, Any], **overrides: Any) -> dict[str, Any]:
    """The full config of a model: the preset named by ``type``, the spec's fields and `overrides`
    merged in that order, every default filled in and validated. Data only: nothing is built.

    The result's ``type`` is ``world-model`` (every part given, no preset under it) and its ``preset``
    names the preset it was merged over, so a config says what was built and where it came from.
    """
    return {"type": WORLD_MODEL_TYPE, **_model_config(spec, overrides).to_dict()}


def _model_config(spec: str | Mapping[str, Any], overrides: Mapping[str, Any]) -> WorldModelConfig:
    """The validated config of :func:`resolve_model_config`, as the object a ``WorldModel`` is built from."""
    name, fields = split_spec("model", spec)
    merged = deep_merge(fields, overrides)
    if name != WORLD_MODEL_TYPE:
        preset = component_entry("model", name).obj
        merged = {**_over_preset(preset(), merged, size=getattr(preset, "size", None)), "preset": name}
    return WorldModelConfig.from_dict(merged, owner=f"model {name!r}")


def _over_preset(preset: Mapping[str, Any], fields: Mapping[str, Any], size: str | None = None) -> dict[str, Any]:
    """`fields` merged over a preset's config (a part named by its type alone is that part, merged too).

    A part given another ``type`` replaces the preset's but keeps the preset's values of the fields that
    every part of its kind has (its base config: a tokenizer's ``grid_size`` and ``quantizer``, a
    forecaster's ``grid_extent`` and ``mixer``, ...), which mean the same in every family; at a sized
    preset (``-tiny``), the new family's own size of that name comes too, when it declares one
    (``Component.sizes``). So ``build_model("occworld-tiny", tokenizer="mypkg:tok")`` builds mypkg's
    tokenizer at its tiny size on the 64 x 64 x 8 grid.
    """
    fields = {k: {"type": v} if k in PARTS and isinstance(v, str) else v for k, v in fields.items()}
    for part in PARTS:  # older spellings become today's before they meet the preset's (Config.upgrade)
        given = fields.get(part)
        if isinstance(given, Mapping):
            name = given.get("type") or preset.get(part, {}).get("type")
            if name is not None:
                fields[part] = lookup(part, name).Config.upgrade(dict(given))
    merged = deep_merge(preset, fields)
    for part in PARTS:
        old, new = preset.get(part), fields.get(part)
        if isinstance(old, Mapping) and isinstance(new, Mapping) and new.get("type", old["type"]) != old["type"]:
            shared = {f.name for f in dataclasses.fields(base_of(part).Config)}
            family = lookup(part, new["type"]).sizes.get(size, {}) if size else {}
            merged[part] = deep_merge(deep_merge({k: v for k, v in old.items() if k in shared}, family), new)
    return merged


@provide("build-model")  # for occworlds.build("model", spec), which the core cannot import from here
def build_model(spec: str | Mapping[str, Any], *, pretrained: bool | None = None, **overrides: Any) -> WorldModel:
    """Build a world model from a preset name, a config dict, a zoo name or a Hub name.

    A zoo name (``cascadeocc-tiny.synthetic``) or ``hf-hub:org/name[@revision]`` comes with its
    weights, in eval mode; ``pretrained=False`` builds a zoo name's architecture untrained instead. A
    preset with ``pretrained=True`` loads the zoo entry marked as its default. With weights, `overrides`
    may only change fields that leave the weights' shapes alone.

    >>> model = build_model("cascadeocc-tiny", tokenizer={"codebook_size": 128})
    >>> same = build_model(model.config)  # the identical architecture
    >>> trained = build_model("cascadeocc-tiny.synthetic")  # doctest: +SKIP
    """
    if isinstance(spec, str) and _names_weights(spec):
        if pretrained is False:
            if spec.startswith(HUB_PREFIX):
                raise ValueError(f"{spec} names weights on the Hub; to build an architecture, name its preset.")
            return build_model(read_checkpoint(resolve(spec)).config, **overrides)  # the weights' architecture
        return WorldModel.from_pretrained(spec, **overrides)
    if pretrained:
        if not isinstance(spec, str):
            raise ValueError("build_model(..., pretrained=True) takes a preset or zoo name, not a config.")
        return build_model(service("zoo")().default_for(spec).name, **overrides)
    return WorldModel(_model_config(spec, overrides))


def _names_weights(name: str) -> bool:
    """A Hub name or a zoo name (``architecture.tag``): presets have neither a prefix nor a dot."""
    return name.startswith(HUB_PREFIX) or "." in name


def get_config(name: str) -> dict[str, Any]:
    """The full resolved config of a registered preset."""
    return resolve_model_config(name)


def list_models(pattern: str = "*", *, pretrained: bool = False) -> list[str]:
    """Registered model presets matching the shell-style `pattern`, e.g. ``list_models("cascade*")``.

    With ``pretrained=True``, the zoo's loadable model names instead (``architecture.tag``), those whose
    name or architecture matches: ``list_models("cascadeocc-tiny", pretrained=True)``.
    """
    if not pretrained:
        return list_components("model", pattern)
    return service("zoo")().loadable(pattern, kind="model")
