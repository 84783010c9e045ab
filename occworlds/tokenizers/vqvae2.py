"""CascadeOcc's multi-scale scene tokenizer: a hierarchical VQ-VAE-2 (paper section 2.1, eq. 1-2).

Levels are numbered as in the paper, k = 1 (finest) .. L (coarsest); module lists below are indexed
by k - 1, while tokens, codes and codebooks go out coarse first, like every tokenizer's.

- Encoders run fine to coarse (eq. 1): ``e_1`` is OccWorld's encoder output on the 50 x 50 grid and
  ``e_k = E_k(e_{k-1})`` halves the grid (3x3 stride-2 conv, so 25 -> 13).
- Quantization runs coarse to fine (eq. 2): ``z_L = Q_L(e_L)``, and for finer levels
  ``z_k = Q_k(conv1x1(concat(e_k, h_{k+1})))`` with ``h_{k+1} = D_{k+1}(z_{k+1})`` decoded to level k's
  grid. The 1x1 convolution that reduces the concatenation is VQ-VAE-2's conditioning (Razavi et al.
  2019; rosinality/vq-vae-2-pytorch ``quantize_conv_b``).
- Decoding fuses all quantized levels FPN-style (Lin et al. 2017): a 1x1 lateral conv per level, nearest
  upsampling to the next finer grid and a sum, then a 3x3 conv into OccWorld's decoder.

Default: three levels with 50 x 50, 25 x 25 and 13 x 13 tokens, 512 codes of dimension 128 each.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from ..config import ConfigError
from ..errors import InputError
from ..layers import Checkpointable
from ..registry import register
from .autoencoder import VoxelAutoencoder, VoxelAutoencoderConfig
from .base import QuantizedScale, TokenScale
from .blocks import AttnBlock, Downsample, ResnetBlock, Upsample, group_norm, level_sizes, swish

__all__ = ["VQVAE2"]


@dataclass(kw_only=True)
class VQVAE2Config(VoxelAutoencoderConfig):
    num_levels: int = 3  # L: token scales; each coarser one halves the grid (ceil)
    level_channels: int = 256  # width of the coarser encoders E_k and the conditioning decoders D_k
    codebook_size: int | tuple[int, ...] = 512  # V per level: one int for all, or a tuple, coarse first
    code_dim: int | tuple[int, ...] = 128  # D per level, likewise

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.num_levels < 1:
            raise ConfigError(f"num_levels must be >= 1, got {self.num_levels}.")
        for name in ("codebook_size", "code_dim"):
            value = getattr(self, name)
            if isinstance(value, tuple) and len(value) != self.num_levels:
                raise ConfigError(
                    f"{name} has {len(value)} entries; expected one per level (num_levels = {self.num_levels})."
                )

    def per_level(self, name: str) -> list[int]:
        """A per-level field as a list indexed by k - 1 (finest first)."""
        value = getattr(self, name)
        return [value] * self.num_levels if isinstance(value, int) else list(value)[::-1]

    def token_scales(self) -> tuple[TokenScale, ...]:
        grids = level_sizes(self.base_grid, self.num_levels)
        sizes, dims = self.per_level("codebook_size"), self.per_level("code_dim")
        scales = [TokenScale(grid=g, codebook_size=v, code_dim=d) for g, v, d in zip(grids, sizes, dims)]
        return tuple(scales[::-1])


class CoarseEncoder(Checkpointable):
    """E_k for k >= 2: halve the grid, two ResNet blocks with self-attention, back to z channels."""

    def __init__(self, z_channels: int, width: int, dropout: float) -> None:
        super().__init__()
        self.downsample = Downsample(z_channels)
        self.block = nn.ModuleList([ResnetBlock(z_channels, width, dropout), ResnetBlock(width, width, dropout)])
        self.attn = AttnBlock(width)
        self.norm_out = group_norm(width)
        self.conv_out = nn.Conv2d(width, z_channels, 3, padding=1)

    def forward(self, e: torch.Tensor) -> torch.Tensor:
        h = self.downsample(e)
        for block in self.block:
            h = block(h)
        return self.conv_out(swish(self.norm_out(self.attn(h))))


class ConditionDecoder(Checkpointable):
    """D_k for k >= 2: quantized codes of level k -> features h_k on level k-1's grid."""

    def __init__(self, code_dim: int, width: int, z_channels: int, dropout: float) -> None:
        super().__init__()
        self.conv_in = nn.Conv2d(code_dim, width, 3, padding=1)
        self.block = ResnetBlock(width, width, dropout)
        self.upsample = Upsample(width)
        self.norm_out = group_norm(width)
        self.conv_out = nn.Conv2d(width, z_channels, 3, padding=1)

    def forward(self, z_q: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        h = self.upsample(self.block(self.conv_in(z_q)), size)
        return self.conv_out(swish(self.norm_out(h)))


@register("tokenizer", "vqvae2")
class VQVAE2(VoxelAutoencoder):
    """Multi-scale VQ-VAE-2 with coarse-to-fine quantization and FPN fusion (CascadeOcc, section 2.1).

    >>> tokenizer = VQVAE2(grid_size=(32, 32, 4), base_channels=32, z_channels=16, code_dim=16, level_channels=32)
    >>> [t.shape[-2:] for t in tokenizer.encode(torch.randint(0, 18, (1, 1, 32, 32, 4)))]
    [torch.Size([2, 2]), torch.Size([4, 4]), torch.Size([8, 8])]
    """

    Config = VQVAE2Config
    cfg: VQVAE2Config
    sizes: ClassVar[dict[str, dict[str, Any]]] = {"tiny": {**VoxelAutoencoder.sizes["tiny"], "level_channels": 32}}

    def __init__(self, config: VQVAE2Config | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg = self.cfg
        L, z_ch, width = cfg.num_levels, cfg.z_channels, cfg.level_channels
        dims = cfg.per_level("code_dim")
        self.grids = level_sizes(cfg.base_grid, L)  # finest first
        self.coarse_encoders = nn.ModuleList(CoarseEncoder(z_ch, width, cfg.dropout) for _ in range(L - 1))
        # The coarsest level quantizes e_L alone; finer ones see concat(e_k, h_{k+1}).
        self.quant_convs = nn.ModuleList(nn.Conv2d(z_ch if k == L - 1 else 2 * z_ch, dims[k], 1) for k in range(L))
        self.quantizers = nn.ModuleList(self.build_quantizer(L - 1 - k) for k in range(L))  # scales go coarse first
        self.cond_decoders = nn.ModuleList(  # cond_decoders[k - 1] is D_{k+1}
            ConditionDecoder(dims[k], width, z_ch, cfg.dropout) for k in range(1, L)
        )
        self.laterals = nn.ModuleList(nn.Conv2d(dims[k], z_ch, 1) for k in range(L))
        self.fpn_out = nn.Conv2d(z_ch, z_ch, 3, padding=1)

    def quantize(self, occ: torch.Tensor) -> list[QuantizedScale]:
        batch = occ.shape[0]
        features = [self.encode_voxels(occ)]  # e_1: (B*T, z, h_1, w_1)
        for encoder in self.coarse_encoders:  # eq. 1, fine to coarse
            features.append(encoder(features[-1]))
        out: list[QuantizedScale] = []
        h = None
        for k in reversed(range(self.cfg.num_levels)):  # eq. 2, coarse to fine
            x = features[k] if h is None else torch.cat([features[k], h], dim=1)
            z = self.quant_convs[k](x)
            q = self.quantizers[k](z)
            if k > 0:
                h = self.cond_decoders[k - 1](q.quantized, self.grids[k - 1])
            out.append(QuantizedScale.of(q, z, batch))
        return out  # coarse first

    def decode_codes(self, codes: list[torch.Tensor]) -> torch.Tensor:
        if len(codes) != self.cfg.num_levels:
            raise InputError(f"Expected {self.cfg.num_levels} code maps (coarse first), got {len(codes)}.")
        batch = codes[0].shape[0]
        fused = None
        for k, level_codes in zip(reversed(range(self.cfg.num_levels)), codes):  # top-down FPN
            lateral = self.laterals[k](rearrange(level_codes, "b t d h w -> (b t) d h w"))
            fused = (
                lateral if fused is None else lateral + F.interpolate(fused, size=lateral.shape[-2:], mode="nearest")
            )
        return self.decode_voxels(self.fpn_out(fused), batch)

    def codebooks(self) -> list[torch.Tensor]:
        return [q.codebook for q in reversed(self.quantizers)]
