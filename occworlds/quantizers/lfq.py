"""Lookup-free quantization (Yu et al., "Language Model Beats Diffusion", MAGVIT-v2, ICLR 2024, section 3.1).

The codebook is the corners of a b-dimensional hypercube, {-1, 1}^b, so V = 2^b codes and nothing to look
up: a vector is quantized dimension by dimension to its sign, and its id is the binary number its signs
spell. D-dimensional features are projected to b dimensions and back when D != b. The loss is the
commitment term and MAGVIT-v2's entropy penalty (eq. 5): low entropy of each vector's soft assignment,
high entropy of the batch's average assignment, so that every code is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..config import ConfigError
from ..registry import register
from .base import Quantizer, QuantizerConfig

__all__ = ["LookupFreeQuantizer", "LookupFreeQuantizerConfig"]


@dataclass(kw_only=True)
class LookupFreeQuantizerConfig(QuantizerConfig):
    """``lfq``: the commitment weight and MAGVIT-v2's entropy penalty."""

    beta: float = 0.25  # commitment weight
    entropy_weight: float = 0.1  # MAGVIT-v2's entropy penalty
    entropy_temperature: float = 0.01  # of the soft assignment softmax(-||z - c||^2 / tau)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.codebook_size < 2 or self.codebook_size & (self.codebook_size - 1):
            raise ConfigError(
                f"lfq has 2^b codes (the corners of a b-cube); codebook_size {self.codebook_size} is not a power "
                f"of two: use {2 ** max(1, round(math.log2(max(self.codebook_size, 2))))}."
            )
        if self.entropy_temperature <= 0:
            raise ConfigError(f"entropy_temperature must be > 0, got {self.entropy_temperature}.")


@register("quantizer", "lfq")
class LookupFreeQuantizer(Quantizer):
    """Sign quantization to the 2^b corners of a hypercube, with a straight-through gradient.

    >>> lfq = LookupFreeQuantizer(codebook_size=512, dim=32)
    >>> lfq(torch.randn(2, 32, 8, 8)).indices.shape
    torch.Size([2, 8, 8])
    """

    Config = LookupFreeQuantizerConfig
    cfg: LookupFreeQuantizerConfig

    def __init__(self, config: LookupFreeQuantizerConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        bits, D = self.cfg.codebook_size.bit_length() - 1, self.cfg.dim
        self.project_in = nn.Linear(D, bits) if bits != D else nn.Identity()
        self.project_out = nn.Linear(bits, D) if bits != D else nn.Identity()
        powers = 2 ** torch.arange(bits)
        self.register_buffer("powers", powers, persistent=False)
        corners = (torch.arange(self.cfg.codebook_size)[:, None] // powers) % 2 * 2.0 - 1  # (V, b): code i's signs
        self.register_buffer("corners", corners, persistent=False)

    @property
    def codebook(self) -> torch.Tensor:
        return self.project_out(self.corners)

    def quantize_vectors(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        z = self.project_in(flat)  # (M, b)
        signs = torch.where(z > 0, 1.0, -1.0)
        indices = ((z > 0).long() * self.powers).sum(-1)
        commitment = F.mse_loss(z, signs)
        # -||z - c||^2 = 2 z.c - const over the corners, so the soft assignment is a softmax of z.c.
        log_p = F.log_softmax(2 * z @ self.corners.t() / self.cfg.entropy_temperature, dim=-1)  # (M, V)
        per_vector = -(log_p.exp() * log_p).sum(-1).mean()
        average = log_p.exp().mean(0)
        of_batch = -(average * average.clamp_min(1e-12).log()).sum()
        loss = self.cfg.beta * commitment + self.cfg.entropy_weight * (per_vector - of_batch)
        quantized = z + (signs - z).detach()  # straight through the sign
        return self.project_out(quantized), indices, loss, {"code_entropy": of_batch.detach()}
