"""Finite scalar quantization (Mentzer et al., ICLR 2024): each of d dimensions bounded and rounded to one of
L_i levels, so the codebook is the implicit grid of prod(L_i) points, with no loss and no codes that die.
The tokenizer's D-dimensional codes are projected to d and back, as vector-quantize-pytorch's FSQ does."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

import occworlds
from occworlds.quantizers import Quantizer, QuantizerConfig

__all__ = ["FSQ", "finite_scalar_quantize"]


def finite_scalar_quantize(z: torch.Tensor, levels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., d) -> (codes in [-1, 1], straight through the rounding; digits in [0, L_i)). tanh bounded to
    (L - 1) / 2, shifted half a step for even L, rounds to exactly L values (the paper's section 3.1)."""
    half, offset = (levels - 1) * (1 + 1e-3) / 2, (levels % 2 == 0).to(z.dtype) * 0.5
    bounded = torch.tanh(z + torch.atanh(offset / half)) * half - offset
    width = torch.div(levels, 2, rounding_mode="floor")
    return (bounded + (bounded.round() - bounded).detach()) / width, (bounded.round() + width).long()


@dataclass(kw_only=True)
class FSQConfig(QuantizerConfig):
    levels: tuple[int, ...] = (8, 8, 8)  # their product is the scale's codebook_size (512: the tokenizers')

    def __post_init__(self) -> None:
        if math.prod(self.levels) != self.codebook_size:
            raise occworlds.ConfigError(
                f"fsq:fsq levels {list(self.levels)} make {math.prod(self.levels)} codes, but the scale has "
                f"codebook_size {self.codebook_size}: set the tokenizer's codebook_size to {math.prod(self.levels)}."
            )


@occworlds.register("quantizer", "fsq:fsq")
class FSQ(Quantizer):
    Config = FSQConfig

    def __init__(self, config: FSQConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        levels = torch.tensor(self.cfg.levels)
        self.project_in, self.project_out = nn.Linear(self.cfg.dim, len(levels)), nn.Linear(len(levels), self.cfg.dim)
        self.register_buffer("levels", levels, persistent=False)
        self.register_buffer("radix", torch.cumprod(torch.cat([levels.new_ones(1), levels[:-1]]), 0), persistent=False)
        digits = torch.arange(self.cfg.codebook_size)[:, None] // self.radix % levels  # code j's digits
        self.register_buffer("grid", (digits - levels // 2) / (levels // 2), persistent=False)  # (V, d) in [-1, 1]

    @property
    def codebook(self) -> torch.Tensor:
        return self.project_out(self.grid)

    def quantize_vectors(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        codes, digits = finite_scalar_quantize(self.project_in(flat), self.levels)
        return self.project_out(codes), (digits * self.radix).sum(-1), flat.new_zeros(()), {}
