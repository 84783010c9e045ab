"""Building models from presets, configs and zoo names: ``build_model``, ``get_config``, ``list_models``.

Names, as in timm: ``cascadeocc-tiny`` is a preset (an architecture), ``cascadeocc-tiny.synthetic`` a
zoo entry (that architecture with a weight tag), ``hf-hub:org/name[@revision]`` a Hub repository.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .. import forecasters, mixers, quantizers, tokenizers  # noqa: F401  every built-in family, for loading any kind
from .._utils import deep_merge
from ..config import build, split_spec
from ..errors import InputError, WrongTypeError
from ..hub import HUB_PREFIX, HubMixin, default_zoo, load_checkpoint, read_checkpoint, resolve
from ..registry import list_components, lookup
from .config import WORLD_MODEL_TYPE, WorldModelConfig
from .world_model import WorldModel

__all__ = ["build_model", "from_pretrained", "get_config", "list_models", "resolve_model_config", "save_pretrained"]


def resolve_model_config(spec: str | Mapping[str, Any], **overrides: Any) -> dict[str, Any]:
    """The full config of a model: the preset named by ``type``, the spec's fields and `overrides`
    merged in that order, every default filled in and validated. Data only: nothing is built.

    The result's ``type`` is ``world-model`` (every part given, no preset under it) and its ``preset``
    names the preset it was merged over, so a config says what was built and where it came from.
    """
    name, fields = split_spec("model", spec)
    return {"type": WORLD_MODEL_TYPE, **WorldModelConfig.from_spec(name, deep_merge(fields, overrides)).to_dict()}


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
                raise InputError(f"{spec} names weights on the Hub; to build an architecture, name its preset.")
            return build_model(read_checkpoint(resolve(spec)).config, **overrides)  # the weights' architecture
        return WorldModel.from_pretrained(spec, **overrides)
    if pretrained:
        if not isinstance(spec, str):
            raise InputError("build_model(..., pretrained=True) takes a preset or zoo name, not a config.")
        return build_model(default_zoo().default_for(spec).name, **overrides)
    return build("model", spec, **overrides)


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
    if not pretrained:  # the presets, not the composition they expand into
        return [name for name in list_components("model", pattern) if not isinstance(lookup("model", name), type)]
    return default_zoo().loadable(pattern, kind="model")


def from_pretrained(name_or_path: str | Path, **kwargs: Any) -> Any:
    """Load whatever a checkpoint holds (a world model, a tokenizer, any registered component), in eval mode.

    `name_or_path`: a local folder or ``.safetensors`` file, a zoo name (``occworlds zoo list``, sha256
    checked) or ``hf-hub:org/name[@revision]`` (:func:`occworlds.hub.resolve`). Keyword arguments:
    ``revision``, ``cache_dir``, ``force_download``, ``local_files_only`` and ``token`` for the download;
    ``map_location`` and ``dtype`` to place the module; any other is a config override, for fields that
    leave the weights' shapes alone (validated like any config).
    """
    return load_checkpoint(name_or_path, None, **kwargs)


def save_pretrained(module: HubMixin, folder: str | Path, **kwargs: Any) -> Path:
    """``module.save_pretrained(folder, ...)`` for any world model or registered component."""
    if not isinstance(module, HubMixin):
        raise WrongTypeError(
            f"save_pretrained saves a WorldModel or a registered component, got {type(module).__name__}."
        )
    return module.save_pretrained(folder, **kwargs)
