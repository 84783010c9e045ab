"""The voxel autoencoder shared by OccWorld's VQ-VAE and CascadeOcc's VQ-VAE-2.

Stem: a class embedding with the height folded into channels (200 x 200 x 16 ids -> 128 x 200 x 200)
and OccWorld's 2D ResNet encoder to the finest token grid (50 x 50). Head: OccWorld's decoder back to
200 x 200 and the output layer weight-tied to the class embedding. The quantized bottleneck between
them is what the subclasses differ in.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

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

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.channel_mult:
            raise ConfigError("channel_mult needs at least one level.")
        bad = [level for level in self.attn_levels if not 0 <= level < len(self.channel_mult)]
        if bad:
            raise ConfigError(f"attn_levels {bad} are outside the {len(self.channel_mult)} levels of channel_mult.")
        stride = self.stride
        x, y, _ = self.grid_size
        if x % stride or y % stride:
            raise ConfigError(
                f"grid_size {self.grid_size}: X and Y must be divisible by the encoder stride {stride} "
                f"(2 ** (len(channel_mult) - 1)); e.g. {(max(x // stride, 1) * stride, max(y // stride, 1) * stride)}."
            )

    @property
    def stride(self) -> int:
        """Spatial downsampling from voxels to the finest token grid."""
        return 2 ** (len(self.channel_mult) - 1)

    @property
    def base_grid(self) -> tuple[int, int]:
        """The finest token grid (h, w)."""
        x, y, _ = self.grid_size
        return x // self.stride, y // self.stride


class VoxelAutoencoder(Tokenizer):
    """Folded class embedding, :class:`Encoder2D`, :class:`Decoder2D` and the tied output head."""

    Config = VoxelAutoencoderConfig
    cfg: VoxelAutoencoderConfig

    def __init__(self, config: VoxelAutoencoderConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg = self.cfg
        x, y, z = cfg.grid_size
        folded = z * cfg.class_embed_dim
        layout = dict(
            ch=cfg.base_channels,
            ch_mult=cfg.channel_mult,
            num_res_blocks=cfg.num_res_blocks,
            attn_levels=cfg.attn_levels,
            z_channels=cfg.z_channels,
            dropout=cfg.dropout,
        )
        self.class_embeds = FoldedClassEmbedding(cfg.num_classes, cfg.class_embed_dim)
        self.encoder = Encoder2D(folded, **layout)
        self.decoder = Decoder2D(folded, **layout)
        self._level_sizes = level_sizes((x, y), len(cfg.channel_mult))

    def encode_voxels(self, occ: torch.Tensor) -> torch.Tensor:
        """(B, T, X, Y, Z) ids -> (B*T, z_channels, h, w) features on the finest token grid."""
        self.check_input(occ)
        return self.encoder(self.class_embeds.fold(occ))

    def decode_voxels(self, z: torch.Tensor, batch: int) -> torch.Tensor:
        """(B*T, z_channels, h, w) -> (B, T, X, Y, Z, K) class logits."""
        return self.class_embeds.logits(self.decoder(z, self._level_sizes), batch)
