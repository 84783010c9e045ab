"""Converters from other codebases' state dicts to occworlds names, by explicit rename tables.

Each source is recognised by sentinel keys and mapped with an ordered list of regex rules; after
renaming, the result must load *strictly* into the matching occworlds model, so a rule that misses a
key shows up as a missing or unexpected key, never as silently untrained weights.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import torch

__all__ = [
    "OCCWORLD_RULES",
    "OCCWORLD_VAE_RULES",
    "convert_occworld",
    "convert_occworld_vae",
    "rename_keys",
    "split_in_proj",
    "strip_prefix",
]

Rules = list[tuple[str, str]]

# OccWorld VAERes2D -> occworlds `vqvae`: only the quantizer's parts move.
OCCWORLD_VAE_RULES: Rules = [
    (r"^vqvae\.embedding\.", "quantizer.embedding."),
    (r"^vqvae\.(quant_conv|post_quant_conv)\.", r"\1."),
]


# OccWorld TransVQVAE (vae, transformer, pose_encoder, pose_decoder) -> occworlds `occworld` preset.
# The attention layers are ModuleLists upstream ([attn, norm, ffn, norm] and [attn_t, norm, attn_s,
# norm, ffn, norm]); here they are named modules.
OCCWORLD_RULES: Rules = [
    (r"^vae\.vqvae\.embedding\.", "tokenizer.quantizer.embedding."),
    (r"^vae\.vqvae\.(quant_conv|post_quant_conv)\.", r"tokenizer.\1."),
    (r"^vae\.", "tokenizer."),
    (r"^pose_encoder\.pose_encoder\.", "forecaster.pose_encoder."),
    (r"^pose_decoder\.pose_decoder\.", "forecaster.pose_decoder."),
    (r"^transformer\.(temporal_attentions_(?:en|de)\.\d+\.\d+)\.0\.", r"forecaster.\1.mixer.attn."),
    (r"^transformer\.(temporal_attentions_(?:en|de)\.\d+\.\d+)\.1\.", r"forecaster.\1.norm1."),
    (r"^transformer\.(temporal_attentions_(?:en|de)\.\d+\.\d+)\.2\.", r"forecaster.\1.ffn."),
    (r"^transformer\.(temporal_attentions_(?:en|de)\.\d+\.\d+)\.3\.", r"forecaster.\1.norm2."),
    (r"^transformer\.(pose_attn_(?:en|de)\.\d+\.\d+)\.0\.", r"forecaster.\1.mixer.attn."),
    (r"^transformer\.(pose_attn_(?:en|de)\.\d+\.\d+)\.1\.", r"forecaster.\1.norm1."),
    (r"^transformer\.(pose_attn_(?:en|de)\.\d+\.\d+)\.2\.", r"forecaster.\1.spatial_attn."),
    (r"^transformer\.(pose_attn_(?:en|de)\.\d+\.\d+)\.3\.", r"forecaster.\1.norm2."),
    (r"^transformer\.(pose_attn_(?:en|de)\.\d+\.\d+)\.4\.", r"forecaster.\1.ffn."),
    (r"^transformer\.(pose_attn_(?:en|de)\.\d+\.\d+)\.5\.", r"forecaster.\1.norm3."),
    (r"^transformer\.", "forecaster."),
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
        raise ValueError(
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
        raise ValueError(
            "This is not an OccWorld VAE state dict: 'vqvae.embedding.weight' is missing. "
            "For a full OccWorld checkpoint, take the keys under 'vae.' first."
        )
    return rename_keys(state_dict, OCCWORLD_VAE_RULES)
