"""The voxel autoencoder shared by OccWorld's VQ-VAE and CascadeOcc's VQ-VAE-2.

Stem: a class embedding with the height folded into channels (200 x 200 x 16 ids -> 128 x 200 x 200)
and OccWorld's 2D ResNet encoder to the finest token grid (50 x 50). Head: OccWorld's decoder back to
200 x 200 and the output layer weight-tied to the class embedding. The quantized bottleneck between
them is what the subclasses differ in.

``patch_size`` p > 1 (ours; OccWorld has p = 1) also folds each p x p block of columns into channels
before the encoder (space to depth, as a ViT's patch embedding) and unfolds the decoder's output the
same way, so that the ResNet levels run on a p times coarser grid. At CPU scale this learns much faster
per step than full-resolution levels of the same cost (docs/tokenizers.md, "Patches").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
import torch.nn.functional as F

from ..config import ConfigError
from .base import Tokenizer, TokenizerConfig
from .blocks import Decoder2D, Encoder2D, FoldedClassEmbedding, level_sizes

__all__ = ["VoxelAutoencoder", "VoxelAutoencoderConfig"]


@dataclass(kw_only=True)
class VoxelAutoencoderConfig(TokenizerConfig):
    """Stem and head of the convolutional tokenizers; the defaults are OccWorld's ``train_vqvae.py``."""

    class_embed_dim: int = 8  # E, OccWorld's `expansion`: channels per height slice
    base_channels: int = 64
    channel_mult: tuple[int, ...] = (1, 2, 4)  # one level per entry; each but the last halves the grid
    num_res_blocks: int = 2
    attn_levels: tuple[int, ...] = (2,)  # levels with self-attention after each block (OccWorld: the 50 x 50 one)
    z_channels: int = 128
    dropout: float = 0.0
    patch_size: int = 1  # p: p x p voxel columns folded into channels before the encoder; 1 = OccWorld

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.channel_mult:
            raise ConfigError("channel_mult needs at least one level.")
        if self.patch_size < 1:
            raise ConfigError(f"patch_size must be >= 1 (1: no patches, OccWorld), got {self.patch_size}.")
        bad = [level for level in self.attn_levels if not 0 <= level < len(self.channel_mult)]
        if bad:
            raise ConfigError(f"attn_levels {bad} are outside the {len(self.channel_mult)} levels of channel_mult.")
        stride = self.stride
        x, y, _ = self.grid_size
        if x % stride or y % stride:
            raise ConfigError(
                f"grid_size {self.grid_size}: X and Y must be divisible by the encoder stride {stride} "
                f"(patch_size * 2 ** (len(channel_mult) - 1)); "
                f"e.g. {(max(x // stride, 1) * stride, max(y // stride, 1) * stride)}."
            )

    @property
    def stride(self) -> int:
        """Spatial downsampling from voxels to the finest token grid."""
        return self.patch_size * 2 ** (len(self.channel_mult) - 1)

    @property
    def base_grid(self) -> tuple[int, int]:
        """The finest token grid (h, w)."""
        x, y, _ = self.grid_size
        return x // self.stride, y // self.stride


class VoxelAutoencoder(Tokenizer):
    """Folded class embedding, :class:`Encoder2D`, :class:`Decoder2D` and the tied output head."""

    Config = VoxelAutoencoderConfig
    cfg: VoxelAutoencoderConfig
    sizes: ClassVar[dict[str, dict[str, Any]]] = {
        # CPU size, for a 64 x 64 x 8 grid: 32 x 32 finest tokens, one per 2 x 2 columns. Finer than the
        # full size's 4 x 4 columns per token because at 64 x 64 x 8 a 4 x 4 x 8 token cannot hold the
        # small classes (docs/tokenizers.md, "Small classes").
        "tiny": {
            # 2 x 2 columns folded into channels and one ResNet level on the token grid: the same tokens as
            # two levels, learnt several times faster per step on a CPU (docs/tokenizers.md, "Patches").
            "patch_size": 2,
            "channel_mult": [1],
            "attn_levels": [],
            "base_channels": 32,
            "z_channels": 32,
            "code_dim": 32,
            "codebook_size": 512,
            # OccWorld's learned codebook collapses to a handful of codes at this size (perplexity < 5 of
            # 256 after 200 steps); EMA updates, k-means seeding and dead-code restarts keep it in use.
            "quantizer": {"type": "ema-vq", "kmeans_init": True, "dead_code_threshold": 0.02},
        }
    }

    def __init__(self, config: VoxelAutoencoderConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg = self.cfg
        x, y, z = cfg.grid_size
        p = cfg.patch_size
        channels = z * cfg.class_embed_dim * p * p  # a p x p block of folded columns
        layout = dict(
            ch=cfg.base_channels,
            ch_mult=cfg.channel_mult,
            num_res_blocks=cfg.num_res_blocks,
            attn_levels=cfg.attn_levels,
            z_channels=cfg.z_channels,
            dropout=cfg.dropout,
        )
        self.class_embeds = FoldedClassEmbedding(cfg.num_classes, cfg.class_embed_dim)
        self.encoder = Encoder2D(channels, **layout)
        self.decoder = Decoder2D(channels, **layout)
        self._level_sizes = level_sizes((x // p, y // p), len(cfg.channel_mult))

    def encode_voxels(self, occ: torch.Tensor) -> torch.Tensor:
        """(B, T, X, Y, Z) ids -> (B*T, z_channels, h, w) features on the finest token grid."""
        folded = self.class_embeds.fold(occ)  # (B*T, Z*E, X, Y)
        p = self.cfg.patch_size
        return self.encoder(folded if p == 1 else F.pixel_unshuffle(folded, p))  # in: (B*T, Z*E*p*p, X/p, Y/p)

    def decode_voxels(self, z: torch.Tensor, batch: int) -> torch.Tensor:
        """(B*T, z_channels, h, w) -> (B, T, X, Y, Z, K) class logits."""
        h, p = self.decoder(z, self._level_sizes), self.cfg.patch_size
        return self.class_embeds.logits(h if p == 1 else F.pixel_shuffle(h, p), batch)
