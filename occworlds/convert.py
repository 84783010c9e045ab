"""Converters from other codebases' state dicts to occworlds names, by explicit rename tables.

Each source is recognised by sentinel keys and mapped with an ordered list of regex rules; after
renaming, the result must load *strictly* into the matching occworlds model, so a rule that misses a
key shows up as a missing or unexpected key, never as silently untrained weights.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import torch

__all__ = ["OCCWORLD_VAE_RULES", "convert_occworld_vae", "rename_keys", "strip_prefix"]

Rules = list[tuple[str, str]]

# OccWorld VAERes2D -> occworlds `vqvae`: only the quantizer's parts move.
OCCWORLD_VAE_RULES: Rules = [
    (r"^vqvae\.embedding\.", "quantizer.embedding."),
    (r"^vqvae\.(quant_conv|post_quant_conv)\.", r"\1."),
]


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
        raise ValueError(
            "This is not an OccWorld VAE state dict: 'vqvae.embedding.weight' is missing. "
            "For a full OccWorld checkpoint, take the keys under 'vae.' first."
        )
    return rename_keys(state_dict, OCCWORLD_VAE_RULES)
