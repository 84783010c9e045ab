"""The saved-model format: a folder (or its lone weights file) that loads without its code.

A saved model is a folder::

    config.json          the config: the model's own fields at the top (``type``, ``preset``, ``tokenizer``,
                         ``forecaster``, ...), plus ``occupancy`` (the grid, voxels and classes it expects)
                         and ``occworlds`` (the kind of module, the format version, the library version)
    model.safetensors    the state dict; its header repeats config.json, so the file alone loads too
    card.json            the card's facts as data, when given: name, description, licence, datasets,
                         training provenance, metrics
    README.md            the model card (``huggingface_hub.ModelCard``), kept if it exists unless asked

Saving writes and replaces only these files, each atomically, and never removes others: saving into a
run folder leaves its checkpoints alone. Reading checks config.json against the weights' header (one
source of truth: a folder holding parts of two saves is refused), and weights load strictly: a missing
or unexpected key is an error that lists them. Nothing is ever unpickled.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from packaging.version import InvalidVersion, Version
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from .._io import atomic_write, save_safetensors
from .._utils import printable, shell_command
from .._version import __version__
from ..contract import OccupancySpec
from ..errors import OccworldsError, WrongTypeError
from ..registry import UnknownComponentError, entry_of, list_components

__all__ = [
    "CONFIG_KEY",
    "FORMAT_VERSION",
    "RESERVED",
    "CheckpointError",
    "CheckpointInfo",
    "check_plugins",
    "load_weights",
    "read_checkpoint",
    "requirement",
    "write_checkpoint",
]

FORMAT_VERSION = 3  # 3: typed quantizer specs and the providers of the parts

CONFIG_KEY = "occworlds.config"  # the safetensors header entry that repeats config.json

RESERVED = ("occworlds", "occupancy")  # config.json's keys beside the config's own fields


class CheckpointError(OccworldsError, ValueError):
    """A checkpoint that cannot be loaded as asked: corrupt, another architecture, a newer format..."""


@dataclass(frozen=True)
class CheckpointInfo:
    """What a saved model says of itself, read without building it."""

    kind: str  # the registry kind: model, tokenizer, mixer, forecaster
    config: dict[str, Any]  # the config, with its registered ``type``
    occupancy: OccupancySpec | None  # the occupancy it expects (tokenizers and models)
    card: dict[str, Any]  # card.json's facts ({} when there are none)
    format_version: int
    library_version: str
    components: tuple[dict[str, Any], ...] = ()  # each registered part: kind, type, distribution, version

    @property
    def plugins(self) -> list[dict[str, Any]]:
        """The installed distributions besides occworlds that provided parts, one entry each."""
        seen: dict[str, dict[str, Any]] = {}
        for part in self.components:
            if part.get("distribution") not in (None, "occworlds"):
                seen.setdefault(part["distribution"], part)
        return list(seen.values())


def _components(module: torch.nn.Module) -> list[dict[str, Any]]:
    """Every registered part of `module` (itself included), once each, with the package that provides it."""
    parts: dict[tuple[str, str], dict[str, Any]] = {}
    for sub in module.modules():
        try:
            entry = entry_of(type(sub))
        except UnknownComponentError:  # containers and layers, or a world model: not registered parts
            continue
        parts.setdefault(
            (entry.kind, entry.name),
            {"kind": entry.kind, "type": entry.name, "distribution": entry.distribution, "version": entry.version},
        )
    return list(parts.values())


def _config_document(module: torch.nn.Module) -> dict[str, Any]:
    """config.json's content for `module`: its config, occupancy spec, format and the providers of its parts."""
    kind, config = module.hub_kind(), module.config
    clash = sorted(set(config) & set(RESERVED))
    if clash:  # pragma: no cover - a component with such a field is a bug in the component
        raise WrongTypeError(f"{type(module).__name__}'s config has fields {clash}, which config.json reserves.")
    occupancy = getattr(module, "occupancy", None)
    return {
        **config,
        "occupancy": None if occupancy is None else occupancy.to_dict(),
        "occworlds": {
            "kind": kind,
            "format_version": FORMAT_VERSION,
            "library_version": __version__,
            "components": _components(module),
        },
    }


def write_checkpoint(module: torch.nn.Module, folder: Path, dtype: torch.dtype | None = None) -> None:
    """model.safetensors, then config.json, each written atomically. Interrupted in between, the folder
    holds a new header and an old config.json, which loading refuses rather than mixes."""
    text = json.dumps(_config_document(module), indent=2, sort_keys=True)
    state = {k: v.detach().contiguous().cpu() for k, v in module.state_dict().items()}
    if dtype is not None:
        state = {k: v.to(dtype) if v.is_floating_point() else v for k, v in state.items()}
    metadata = {"format": "pt", CONFIG_KEY: text}
    atomic_write(folder / "model.safetensors", lambda tmp: save_safetensors(state, tmp, metadata))
    atomic_write(folder / "config.json", lambda tmp: tmp.write_text(text + "\n", encoding="utf-8"))


def _parse(text: str, what: str) -> dict[str, Any]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise CheckpointError(
            f"{what} is not valid JSON ({error}); the file is damaged, save or download it again."
        ) from error
    if not isinstance(data, dict):
        raise CheckpointError(f"{what} is not an occworlds checkpoint's (it holds a {type(data).__name__}).")
    return data


def _header(weights: Path) -> dict[str, Any] | None:
    try:
        with safe_open(str(weights), "pt") as f:
            raw = (f.metadata() or {}).get(CONFIG_KEY)
    except (SafetensorError, OSError) as error:
        raise CheckpointError(f"{weights} is corrupt or truncated ({error}). Download or save it again.") from error
    return None if raw is None else _parse(raw, f"{weights}: the occworlds config in its metadata")


def _info(document: dict[str, Any], source: Path, card: dict[str, Any]) -> CheckpointInfo:
    """The checkpoint described by a config document, in this format or the first one."""
    if document.get("format") == "occworlds":  # format 1: {"format", "kind", "config", "card", ...}
        meta, config, occupancy = document, document.get("config"), None
        card = card or document.get("card", {})
    else:
        meta = document.get("occworlds")
        if not isinstance(meta, dict):
            raise CheckpointError(
                f"{source} is not an occworlds checkpoint (no 'occworlds' entry naming its kind and format)."
            )
        config = {k: v for k, v in document.items() if k not in RESERVED}
        occupancy = document.get("occupancy")
    if meta.get("format_version", 0) > FORMAT_VERSION:
        raise CheckpointError(
            f"{source} was saved in format version {meta['format_version']}, newer than this occworlds "
            f"({__version__}) reads ({FORMAT_VERSION}). Upgrade: pip install -U occworlds."
        )
    if not isinstance(meta.get("kind"), str) or not isinstance(config, dict) or "type" not in config:
        raise CheckpointError(
            f"{source}: its occworlds metadata lacks a kind or a config with a 'type'; the file is damaged or "
            "was edited by hand: save it again with save_pretrained."
        )
    try:
        spec = None if occupancy is None else OccupancySpec.from_dict(occupancy)
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{source}: its occupancy spec is invalid ({error}).") from error
    components = meta.get("components", [])
    if not isinstance(components, list) or not all(
        isinstance(c, dict) and isinstance(c.get("kind"), str) and isinstance(c.get("type"), str) for c in components
    ):
        raise CheckpointError(
            f"{source}: its list of components is damaged (each must name a kind and a type); save or download it "
            "again."
        )
    return CheckpointInfo(
        kind=meta["kind"],
        config=config,
        occupancy=spec,
        card=card,
        format_version=meta.get("format_version", 1),
        library_version=meta.get("library_version", "?"),
        components=tuple(components),
    )


def read_checkpoint(path: str | Path) -> CheckpointInfo:
    """What a saved folder, or a lone ``.safetensors`` file of one, holds: from config.json checked
    against the weights' header, or from the header alone."""
    path = Path(path)
    if not path.is_dir():
        document = _header(path)
        if document is None:
            raise CheckpointError(f"{path} carries no occworlds config in its header; pass its folder instead.")
        return _info(document, path, {})
    config_path, weights = path / "config.json", path / "model.safetensors"
    if not config_path.is_file():
        raise CheckpointError(f"{path} has no config.json: not an occworlds model folder.")
    document = _parse(config_path.read_text(encoding="utf-8"), str(config_path))
    header = _header(weights) if weights.is_file() else None
    if header is not None and header != document:
        raise CheckpointError(
            f"{config_path} and the header of {weights.name} describe different models: the folder holds parts "
            "of two saves (one was interrupted or a file was copied over). Save or download it again."
        )
    card_path = path / "card.json"
    card = _parse(card_path.read_text(encoding="utf-8"), str(card_path)) if card_path.is_file() else {}
    return _info(document, config_path, card)


def load_weights(model: torch.nn.Module, weights: str | Path | Mapping[str, torch.Tensor], *, source: str = "") -> None:
    """Load a state dict, or a safetensors file of one, into `model` strictly; errors list the keys
    that do not fit. `source` names a given state dict in errors."""
    if isinstance(weights, Mapping):
        state, source = dict(weights), source or "the state dict"
    else:
        source = str(weights)
        try:
            state = load_file(source)
        except (SafetensorError, OSError, ValueError) as error:
            raise CheckpointError(f"{source} is corrupt or truncated ({error}). Download or save it again.") from error
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(state) & set(expected) if state[k].shape != expected[k].shape)
    if missing or unexpected or wrong:
        parts = []
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("with another shape", wrong)):
            if keys:
                parts.append(f"{len(keys)} {label}: {', '.join(keys[:8])}{' ...' if len(keys) > 8 else ''}")
        raise CheckpointError(f"{source} does not fit this architecture: {'; '.join(parts)}.")
    model.load_state_dict(state, strict=True)


def check_plugins(info: CheckpointInfo, path: Path) -> None:
    """Name the packages to install when a checkpoint's parts come from plugins that are not here."""
    missing = [p for p in info.components if p["type"] not in list_components(p["kind"])]
    if not missing:
        return
    parts = ", ".join(
        f"{p['kind']} {printable(repr(p['type']))} ({printable(str(p.get('distribution') or 'local code'))})"
        for p in missing
    )
    named = [p for p in missing if p.get("distribution")]
    requirements = sorted({requirement(p["distribution"], p.get("version")) for p in named} - {None})
    if len(requirements) < len({p["distribution"] for p in named}):  # a name from the file is not a package's
        advice = "Some of the packages it names are not valid package names: install the plugins by hand"
    elif requirements:
        advice = f"Install them: {shell_command('pip', 'install', *requirements)}"
    else:
        advice = "Register them before loading"
    raise CheckpointError(f"{path} needs parts that are not registered here: {parts}. {advice}, then load it again.")


DISTRIBUTION = re.compile(r"[A-Za-z0-9]([A-Za-z0-9._-]*[A-Za-z0-9])?")  # PEP 508's name


def requirement(distribution: object, version: object) -> str | None:
    """``name>=version`` for pip, or None unless `distribution` is a package name and `version` a version
    as the packaging standards write them (PEP 508, PEP 440): names read from a checkpoint are printed
    for a person to paste, and must not carry anything else."""
    if not isinstance(distribution, str) or not DISTRIBUTION.fullmatch(distribution):
        return None
    try:
        return f"{distribution}>={Version(str(version))}" if version else distribution
    except InvalidVersion:
        return None
