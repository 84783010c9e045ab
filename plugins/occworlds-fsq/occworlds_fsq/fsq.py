"""Finite scalar quantization (Mentzer et al., "Finite Scalar Quantization: VQ-VAE Made Simple", 2023).

Each of the d code dimensions is squashed to a bounded range and rounded to one of L_i levels, so the
codebook is the implicit grid of prod(L_i) points: nothing to learn, no commitment loss, no codes that
die. Here it replaces the learned codebook of OccWorld's VQ-VAE; encoder and decoder are occworlds'
voxel autoencoder, unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from einops import rearrange
from torch import nn

import occworlds
from occworlds.tokenizers import QuantizedScale, TokenScale, VoxelAutoencoder, VoxelAutoencoderConfig

__all__ = ["FSQTokenizer", "finite_scalar_quantize"]


def finite_scalar_quantize(z: torch.Tensor, levels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., d) features -> (codes, continuous, digits), each (..., d): the codes on the grid in
    [-1, 1] (gradients pass straight through the rounding), the bounded features before rounding on
    the same scale, and the integer level of each dimension in [0, L_i).

    The bound is ``tanh`` scaled to (L - 1) / 2 and, for even L, shifted by half a step, so that
    rounding yields exactly L values (the paper's section 3.1).
    """
    half = (levels - 1) * (1 + 1e-3) / 2  # the margin keeps tanh's limits from rounding to an extra value
    offset = (levels % 2 == 0).to(z.dtype) * 0.5
    bounded = torch.tanh(z + torch.atanh(offset / half)) * half - offset
    rounded = bounded + (bounded.round() - bounded).detach()  # straight-through estimator
    width = torch.div(levels, 2, rounding_mode="floor")
    return rounded / width, bounded / width, (bounded.round() + width).long()


@dataclass(kw_only=True)
class FSQConfig(VoxelAutoencoderConfig):
    levels: tuple[int, ...] = (8, 5, 5, 5)  # 1000 codes in 4 dimensions (the paper's Table 1)

    def token_scales(self) -> tuple[TokenScale, ...]:
        return (TokenScale(grid=self.base_grid, codebook_size=math.prod(self.levels), code_dim=len(self.levels)),)


@occworlds.register("tokenizer", "fsq:fsq")
class FSQTokenizer(VoxelAutoencoder):
    """OccWorld's VQ-VAE with FSQ instead of a learned codebook: one scale, prod(levels) tokens.

    >>> tokenizer = FSQTokenizer(grid_size=(32, 32, 4), base_channels=16, z_channels=16)
    >>> [t.shape for t in tokenizer.encode(torch.randint(0, 18, (1, 2, 32, 32, 4)))]
    [torch.Size([1, 2, 8, 8])]
    """

    Config = FSQConfig
    cfg: FSQConfig

    def __init__(self, config: FSQConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        d = len(self.cfg.levels)
        self.quant_conv = nn.Conv2d(self.cfg.z_channels, d, 1)
        self.post_quant_conv = nn.Conv2d(d, self.cfg.z_channels, 1)
        levels = torch.tensor(self.cfg.levels)
        self.register_buffer("levels", levels, persistent=False)
        self.register_buffer("radix", torch.cumprod(torch.cat([levels.new_ones(1), levels[:-1]]), 0), persistent=False)
        # The implicit codebook: code j's digits are (j // radix) % levels.
        ids = torch.arange(math.prod(self.cfg.levels))[:, None]
        digits = (ids // self.radix) % levels
        width = torch.div(levels, 2, rounding_mode="floor")
        self.register_buffer("codebook", (digits - width).float() / width, persistent=False)  # (V, d)

    def quantize(self, occ: torch.Tensor) -> list[QuantizedScale]:
        batch = occ.shape[0]
        z = self.quant_conv(self.encode_voxels(occ))  # (B*T, d, h, w)
        codes, continuous, digits = finite_scalar_quantize(rearrange(z.float(), "n d h w -> n h w d"), self.levels)
        indices = (digits * self.radix).sum(-1)  # (B*T, h, w)
        counts = torch.bincount(indices.flatten(), minlength=self.codebook.shape[0]).float()
        probs = counts / counts.sum()
        stats = {
            "perplexity": torch.exp(-(probs * probs.clamp_min(1e-12).log()).sum()),
            "usage": (counts > 0).float().mean(),
        }
        per_frame = "(b t) h w d -> b t d h w"
        return [
            QuantizedScale(
                indices=rearrange(indices, "(b t) h w -> b t h w", b=batch),
                codes=rearrange(codes.to(z.dtype), per_frame, b=batch),
                features=rearrange(continuous, per_frame, b=batch),
                loss=z.new_zeros(()),  # FSQ has no codebook or commitment loss
                stats=stats,
            )
        ]

    def decode_codes(self, codes: list[torch.Tensor]) -> torch.Tensor:
        (codes_btdhw,) = codes
        z = self.post_quant_conv(rearrange(codes_btdhw, "b t d h w -> (b t) d h w"))
        return self.decode_voxels(z, codes_btdhw.shape[0])

    def codebooks(self) -> list[torch.Tensor]:
        return [self.codebook]
