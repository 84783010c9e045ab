"""Pretrained models on disk: safetensors weights that carry their own config, loaded strictly.

A saved model is a folder::

    config.json          {"format": "occworlds", "format_version": 1, "kind": "model" | "tokenizer",
                          "library_version": ..., "config": {...the full resolved config...}, "card": {...}}
    model.safetensors    the state dict; its metadata repeats config.json under "occworlds.config"
    README.md            a model card

``from_pretrained`` rebuilds the model from the config through the registries (never from import
paths) and loads the weights strictly: any missing or unexpected key is an error that lists them.
Nothing is ever unpickled. It takes a local folder or file, a zoo name (:mod:`occworlds.zoo`) or a
Hugging Face repo id; downloads go through ``huggingface_hub`` and its cache, so they work offline
once cached.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from huggingface_hub import HfApi, hf_hub_download
from huggingface_hub.errors import (
    EntryNotFoundError,
    GatedRepoError,
    LocalEntryNotFoundError,
    RepositoryNotFoundError,
    RevisionNotFoundError,
)
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from . import __version__
from ._io import atomic_folder, save_safetensors
from .config import build
from .models import WorldModel, build_model

__all__ = [
    "FORMAT_VERSION",
    "CheckpointError",
    "from_pretrained",
    "hub_download",
    "load_weights",
    "push_to_hub",
    "read_config",
    "save_pretrained",
]

FORMAT_VERSION = 1
CONFIG_KEY = "occworlds.config"


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded as asked: corrupt, another architecture, a newer format..."""


def _kind_and_config(model: torch.nn.Module) -> tuple[str, dict[str, Any]]:
    if isinstance(model, WorldModel):
        return "model", model.config
    if hasattr(model, "config") and isinstance(model.config, dict) and "type" in model.config:
        return "tokenizer", model.config
    raise TypeError(f"save_pretrained saves a WorldModel or a registered tokenizer, got {type(model).__name__}.")


def _card(meta: dict[str, Any]) -> str:
    card = meta.get("card", {})
    lines = [
        "---",
        "library_name: occworlds",
        f"license: {card.get('license', 'apache-2.0')}",
        "tags: [occupancy, world-model, autonomous-driving, occworlds]",
        "---",
        "",
        f"# {card.get('name', meta['config'].get('type', 'occworlds model'))}",
        "",
        card.get("description", "An occworlds model."),
        "",
        "```python",
        "import occworlds",
        "model = occworlds.from_pretrained(PATH_OR_REPO_ID)",
        "```",
        "",
        f"- kind: {meta['kind']}; architecture: `{meta['config'].get('type')}`",
        f"- occworlds {meta['library_version']}, format version {meta['format_version']}",
    ]
    for key in ("training_data", "recipe", "metrics"):
        if key in card:
            value = card[key]
            lines.append(f"- {key.replace('_', ' ')}: {json.dumps(value) if isinstance(value, dict) else value}")
    return "\n".join(lines) + "\n"


def save_pretrained(
    model: torch.nn.Module,
    folder: str | Path,
    *,
    card: dict[str, Any] | None = None,
    dtype: torch.dtype | None = None,
) -> Path:
    """Save `model` (a world model or a tokenizer) to `folder`, atomically: a temporary folder is
    written in full and then renamed, so an interrupted save leaves the previous one intact.

    `card` (name, description, license, training_data, recipe, metrics) goes into the model card.
    `dtype` (e.g. ``torch.float16``) stores the floating-point tensors smaller; they load back into
    the model's own dtype.
    """
    folder = Path(folder)
    kind, config = _kind_and_config(model)
    meta = {
        "format": "occworlds",
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "library_version": __version__,
        "config": config,
        "card": card or {},
    }
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    if dtype is not None:
        state = {k: v.to(dtype) if v.is_floating_point() else v for k, v in state.items()}
    metadata = {
        "format": "pt",
        CONFIG_KEY: json.dumps(meta),
        "occworlds.version": __version__,
        "occworlds.format_version": str(FORMAT_VERSION),
    }
    with atomic_folder(folder) as tmp:
        save_safetensors(state, tmp / "model.safetensors", metadata)
        (tmp / "config.json").write_text(json.dumps(meta, indent=2, sort_keys=True))
        (tmp / "README.md").write_text(_card(meta))
    return folder


def read_config(path: str | Path) -> dict[str, Any]:
    """The metadata of a saved model: from ``config.json``, or from a lone ``.safetensors`` file's header."""
    path = source = Path(path)
    if path.is_dir():
        meta_path = source = path / "config.json"
        if not meta_path.is_file():
            raise CheckpointError(f"{path} has no config.json: not an occworlds model folder.")
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as error:
            raise CheckpointError(f"{meta_path} is not valid JSON ({error}).") from error
    else:
        try:
            with safe_open(str(path), "pt") as f:
                raw = (f.metadata() or {}).get(CONFIG_KEY)
        except (SafetensorError, OSError) as error:
            raise CheckpointError(f"{path} is not a readable safetensors file ({error}).") from error
        if raw is None:
            raise CheckpointError(f"{path} carries no occworlds config in its metadata; pass its folder instead.")
        try:
            meta = json.loads(raw)
        except json.JSONDecodeError as error:
            raise CheckpointError(
                f"{path}: the occworlds config in its metadata is not valid JSON ({error}); the file is damaged, "
                "save or download it again."
            ) from error
    if not isinstance(meta, dict) or meta.get("format") != "occworlds":
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise CheckpointError(f"{source} is not an occworlds checkpoint (format {found!r}).")
    missing = [key for key in ("kind", "config") if key not in meta]
    if missing or meta["kind"] not in ("model", "tokenizer") or not isinstance(meta["config"], dict):
        raise CheckpointError(
            f"{source}: its occworlds metadata lacks {missing or 'a valid kind (model or tokenizer) and config'}; "
            "the file is damaged or was edited by hand: save it again with save_pretrained."
        )
    if meta.get("format_version", 0) > FORMAT_VERSION:
        raise CheckpointError(
            f"{source} was saved in format version {meta['format_version']}, newer than this occworlds "
            f"({__version__}) reads ({FORMAT_VERSION}). Upgrade: pip install -U occworlds."
        )
    return meta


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


def hub_download(
    repo_id: str,
    filename: str,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    force_download: bool = False,
) -> Path:
    """One file of a Hugging Face repo, from the local cache when it is there (with a pinned 40-hex
    revision, without any network call), else downloaded. Errors say what is missing and what to do."""
    where = f"{repo_id}@{revision or 'main'}/{filename}"
    try:
        path = hf_hub_download(
            repo_id,
            filename,
            revision=revision,
            cache_dir=cache_dir,
            force_download=force_download,
            library_name="occworlds",
            library_version=__version__,
        )
    except LocalEntryNotFoundError as error:  # offline (HF_HUB_OFFLINE=1 or no network) and not cached
        raise CheckpointError(
            f"{where} is not in the Hugging Face cache and the Hub cannot be reached. On a machine with a "
            f"network run `hf download {repo_id} {filename} --revision {revision or 'main'}` (or `occworlds zoo "
            "download NAME`) and copy its cache folder (~/.cache/huggingface/hub) here, or point HF_HUB_CACHE "
            "at a cache that has it."
        ) from error
    except RevisionNotFoundError as error:
        raise CheckpointError(f"{repo_id} has no revision {revision!r}; check the commit on the Hub.") from error
    except (RepositoryNotFoundError, GatedRepoError) as error:
        raise CheckpointError(
            f"The Hub repository {repo_id} does not exist or needs access (log in with `hf auth login`)."
        ) from error
    except EntryNotFoundError as error:
        raise CheckpointError(f"{where} does not exist: is it an occworlds model repository?") from error
    return Path(path)


def _is_repo_id(name: str) -> bool:
    parts = name.split("/")
    return len(parts) == 2 and all(parts) and not name.startswith((".", "~"))


def from_pretrained(
    name_or_path: str | Path,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    force_download: bool = False,
    **overrides: Any,
) -> torch.nn.Module:
    """Rebuild a saved model from its config and load its weights strictly, in eval mode.

    `name_or_path` is, in this order: a folder written by :func:`save_pretrained` or its
    ``model.safetensors``; a zoo name (``occworlds zoo list``), its sha256 checked; or a Hugging Face
    repo id (``org/name``) at `revision` (pin a 40-hex commit for reproducible results). `overrides`
    change config fields that do not touch the weights' shapes (they are validated like any config).
    """
    from .zoo import ZooError, default_zoo

    path = Path(name_or_path)
    name = str(name_or_path)
    if not path.exists():
        zoo = default_zoo()
        if name in zoo:
            path = zoo.locate(name, cache_dir=cache_dir, force_download=force_download)
        elif _is_repo_id(name):
            path = hub_download(
                name, "model.safetensors", revision=revision, cache_dir=cache_dir, force_download=force_download
            )
        elif path.is_absolute() or name.startswith((".", "~")) or name.count("/") > 1 or path.suffix:
            raise FileNotFoundError(f"{path} does not exist.")
        else:
            raise ZooError(
                f"{name} is neither a local path, a zoo name (the zoo has {', '.join(zoo.names())}), nor a "
                "Hugging Face repo id (org/name)."
            )
    meta = read_config(path)
    weights = path / "model.safetensors" if path.is_dir() else path
    config = meta["config"]
    model = build_model(config, **overrides) if meta["kind"] == "model" else build("tokenizer", config, **overrides)
    load_weights(model, weights)
    return model.eval()


def push_to_hub(
    model: torch.nn.Module,
    repo_id: str,
    *,
    card: dict[str, Any] | None = None,
    private: bool | None = None,
    token: str | None = None,
    commit_message: str = "Upload an occworlds model",
) -> str:
    """Save `model` as :func:`save_pretrained` does and upload the folder to `repo_id` (created if
    needed). Returns the commit hash: pin it as ``revision=`` (or in a zoo entry) to load exactly this."""
    api = HfApi(token=token)
    api.create_repo(repo_id, private=private, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        folder = save_pretrained(model, Path(tmp) / "model", card=card)
        commit = api.upload_folder(repo_id=repo_id, folder_path=folder, commit_message=commit_message)
    return commit.oid
