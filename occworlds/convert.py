"""Converters from other codebases' state dicts to occworlds names, by explicit rename tables.

Each source is recognised by sentinel keys and mapped with an ordered list of regex rules; after
renaming, the result must load *strictly* into the matching occworlds model, so a rule that misses a
key shows up as a missing or unexpected key, never as silently untrained weights.
"""

from __future__ import annotations

import pickle
import re
import shlex
from collections.abc import Mapping
from pathlib import Path

import torch

from ._io import sha256_file
from .errors import InputError, MissingFileError
from .forecasters import occworld
from .hub import CheckpointError, load_weights
from .models import build_model, save_pretrained
from .tokenizers import VQVAE, vqvae

__all__ = [
    "OCCWORLD_RULES",
    "OCCWORLD_VAE_RULES",
    "convert_occworld",
    "convert_occworld_vae",
    "import_occworld",
    "read_torch_checkpoint",
    "rename_keys",
    "split_in_proj",
    "strip_prefix",
]

Rules = list[tuple[str, str]]


def under(prefix: str, target: str, rules: Rules) -> Rules:
    """A family's rules for its own keys, applied to the keys under `prefix` of a bigger state dict and
    moved under `target`: ``under("vae.", "tokenizer.", VQVAE rules)``."""
    return [(rf"^{re.escape(prefix)}{pattern.removeprefix('^')}", target + repl) for pattern, repl in rules]


# OccWorld VAERes2D -> occworlds `vqvae`: the tokenizer family's own rules (occworlds.tokenizers.vqvae).
OCCWORLD_VAE_RULES: Rules = vqvae.OFFICIAL_KEY_RULES

# OccWorld TransVQVAE (vae, transformer, pose_encoder, pose_decoder) -> occworlds `occworld` preset: the
# VAE's rules under `vae.`, the forecaster's (occworlds.forecasters.occworld) for the rest.
OCCWORLD_RULES: Rules = [
    *under("vae.", "tokenizer.", vqvae.OFFICIAL_KEY_RULES),
    *under("", "forecaster.", occworld.OFFICIAL_KEY_RULES),
]


def split_in_proj(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``nn.MultiheadAttention``'s packed ``in_proj_{weight,bias}`` (3C rows: q, k, v) -> our
    :class:`~occworlds.layers.Attention`'s ``q_proj`` (C rows) and ``kv_proj`` (2C rows, k then v)."""
    out = {}
    for key, value in state_dict.items():
        if key.endswith(("in_proj_weight", "in_proj_bias")):
            prefix, kind = key.rsplit(".", 1)
            suffix = "weight" if kind == "in_proj_weight" else "bias"
            dim = value.shape[0] // 3
            out[f"{prefix}.q_proj.{suffix}"] = value[:dim].clone()
            out[f"{prefix}.kv_proj.{suffix}"] = value[dim:].clone()
        else:
            out[key] = value
    return out


def convert_occworld(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """An official OccWorld world-model state dict (768 tensors, VAE under ``vae.``) -> the ``occworld``
    preset's. A leading ``module.`` (DistributedDataParallel) is removed first."""
    if state_dict and all(k.startswith("module.") for k in state_dict):
        state_dict = strip_prefix(state_dict, "module.")
    if "transformer.temporal_embeddings.weight" not in state_dict or "vae.vqvae.embedding.weight" not in state_dict:
        raise InputError(
            "This is not an OccWorld world-model state dict: 'transformer.temporal_embeddings.weight' and "
            "'vae.vqvae.embedding.weight' are expected. For the VAE alone use convert_occworld_vae."
        )
    return split_in_proj(rename_keys(state_dict, OCCWORLD_RULES))


def rename_keys(state_dict: Mapping[str, torch.Tensor], rules: Rules) -> dict[str, torch.Tensor]:
    """Apply the first matching (pattern, replacement) rule to every key; unmatched keys stay."""
    compiled = [(re.compile(pattern), repl) for pattern, repl in rules]
    out = {}
    for key, value in state_dict.items():
        for pattern, repl in compiled:
            if pattern.search(key):
                key = pattern.sub(repl, key)
                break
        out[key] = value
    return out


def strip_prefix(state_dict: Mapping[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    """Keys under `prefix` with it removed; other keys are dropped."""
    return {k[len(prefix) :]: v for k, v in state_dict.items() if k.startswith(prefix)}


def convert_occworld_vae(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """An official OccWorld ``VAERes2D`` state dict (222 tensors) -> the ``vqvae`` tokenizer's."""
    if "vqvae.embedding.weight" not in state_dict:
        raise InputError(
            "This is not an OccWorld VAE state dict: 'vqvae.embedding.weight' is missing. "
            "For a full OccWorld checkpoint, take the keys under 'vae.' first."
        )
    return rename_keys(state_dict, OCCWORLD_VAE_RULES)


def read_torch_checkpoint(path: str | Path) -> dict[str, torch.Tensor]:
    """The state dict in a PyTorch checkpoint: a training checkpoint's ``state_dict`` (OccWorld's
    ``{'state_dict', 'optimizer', 'scheduler', 'epoch', 'global_iter'}``) or a bare state dict.

    Read with ``torch.load(weights_only=True)`` and nothing else: a file that needs more than tensors
    and plain containers is refused with what to do, never unpickled.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{path} does not exist.")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        reason = str(error).strip().splitlines()[0]
        raise CheckpointError(
            f"{path} holds Python objects beyond tensors, which torch.load(weights_only=True) refuses to unpickle "
            f"({reason}). occworlds never unpickles them from a downloaded file (they can run code). If you trust "
            "the file, extract its state dict in a throwaway environment:\n"
            "  python -c 'import sys, torch; c = torch.load(sys.argv[1], weights_only=False); "
            f'torch.save(c.get("state_dict", c), "state_dict.pth")\' {shlex.quote(str(path))}\n'
            "and convert state_dict.pth."
        ) from error
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        raise CheckpointError(
            f"{path} is not a readable PyTorch checkpoint: truncated or corrupt ({error})."
        ) from error
    state = checkpoint.get("state_dict", checkpoint) if isinstance(checkpoint, Mapping) else None
    if not isinstance(state, Mapping) or not all(torch.is_tensor(v) for v in state.values()):
        raise CheckpointError(
            f"{path} holds no state dict (a mapping of names to tensors) at its top or under 'state_dict'."
        )
    return dict(state)


def import_occworld(checkpoint: str | Path, out: str | Path) -> Path:
    """Convert OccWorld's released ``latest.pth`` (or a VAE-only checkpoint) into an occworlds folder.

    A world-model checkpoint (VAE under ``vae.``) becomes the ``occworld`` preset, a VAE alone the
    ``vqvae`` tokenizer; both load strictly, so nothing is silently left untrained. Returns `out`.
    """
    state = read_torch_checkpoint(checkpoint)
    if all(k.startswith("module.") for k in state):
        state = strip_prefix(state, "module.")
    if any(k.startswith("transformer.") for k in state):
        model: torch.nn.Module = build_model("occworld")
        load_weights(model, convert_occworld(state), source=str(checkpoint))
        what = "OccWorld world model"
    else:
        vae = strip_prefix(state, "vae.") if any(k.startswith("vae.") for k in state) else state
        model = VQVAE()
        load_weights(model, convert_occworld_vae(vae), source=str(checkpoint))
        what = "OccWorld VQ-VAE"
    card = {
        "name": f"{what} (converted)",
        "description": f"{what} converted by `occworlds convert occworld` from {Path(checkpoint).name}.",
        "training": {"source": f"OccWorld's checkpoint {Path(checkpoint).name} (sha256 {sha256_file(checkpoint)})"},
        "license": "OccWorld's terms (the weights' licence is not stated with them: ask its authors)",
        "training_data": "Occ3D-nuScenes train (OccWorld's training)",
        "datasets": ["occ3d-nuscenes"],
    }
    return save_pretrained(model, out, card=card)
