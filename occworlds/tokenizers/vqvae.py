"""OccWorld's scene tokenizer, ``VAERes2D`` with its ``VectorQuantizer`` (Zheng et al., ECCV 2024).

Upstream: github.com/wzzheng/OccWorld ``model/VAE/vae_2d_resnet.py`` and ``model/VAE/quantizer.py``
(commit 1ee7f77), configured by ``config/train_vqvae.py``. One scale of 50 x 50 tokens with 512 codes
of dimension 128 for a 200 x 200 x 16 grid; 14,168,272 parameters.

State-dict names equal OccWorld's except for the quantizer: ``vqvae.embedding`` is ``quantizer.embedding``
and ``vqvae.{quant_conv,post_quant_conv}`` sit on the tokenizer itself (see :mod:`occworlds.convert`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from einops import rearrange
from torch import nn

from ..registry import register
from .autoencoder import VoxelAutoencoder, VoxelAutoencoderConfig
from .base import QuantizedScale, TokenScale

__all__ = ["OFFICIAL_KEY_RULES", "VQVAE"]

# OccWorld's VAERes2D state dict -> this class's, as (pattern, replacement) rules applied first match
# only (occworlds.convert): only the quantizer's parts move; every other key keeps its name.
OFFICIAL_KEY_RULES: list[tuple[str, str]] = [
    (r"^vqvae\.embedding\.", "quantizer.embedding."),
    (r"^vqvae\.(quant_conv|post_quant_conv)\.", r"\1."),
    (r"^", ""),
]


@dataclass(kw_only=True)
class VQVAEConfig(VoxelAutoencoderConfig):
    codebook_size: int = 512  # V, OccWorld's n_e
    code_dim: int = 128  # D, OccWorld's e_dim

    def token_scales(self) -> tuple[TokenScale, ...]:
        return (TokenScale(grid=self.base_grid, codebook_size=self.codebook_size, code_dim=self.code_dim),)


@register("tokenizer", "vqvae")
class VQVAE(VoxelAutoencoder):
    """Single-scale VQ-VAE: encoder -> 1x1 quant_conv -> VQ -> 1x1 post_quant_conv -> decoder.

    >>> tokenizer = VQVAE(grid_size=(32, 32, 4), base_channels=32, z_channels=16, code_dim=16)
    >>> [t.shape for t in tokenizer.encode(torch.randint(0, 18, (1, 2, 32, 32, 4)))]
    [torch.Size([1, 2, 8, 8])]
    """

    Config = VQVAEConfig
    cfg: VQVAEConfig

    def __init__(self, config: VQVAEConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg = self.cfg
        self.quant_conv = nn.Conv2d(cfg.z_channels, cfg.code_dim, 1)
        self.quantizer = self.build_quantizer(0)
        self.post_quant_conv = nn.Conv2d(cfg.code_dim, cfg.z_channels, 1)

    def quantize(self, occ: torch.Tensor) -> list[QuantizedScale]:
        z = self.quant_conv(self.encode_voxels(occ))  # (B*T, D, h, w)
        return [QuantizedScale.of(self.quantizer(z), z, batch=occ.shape[0])]

    def decode_codes(self, codes: list[torch.Tensor]) -> torch.Tensor:
        (codes_btdhw,) = codes
        z = self.post_quant_conv(rearrange(codes_btdhw, "b t d h w -> (b t) d h w"))
        return self.decode_voxels(z, codes_btdhw.shape[0])

    def codebooks(self) -> list[torch.Tensor]:
        return [self.quantizer.codebook]
