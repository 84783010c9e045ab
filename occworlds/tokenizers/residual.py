"""A residual multi-scale tokenizer in the manner of VAR (Tian et al. 2024) and I2-World (Liao et al. 2025).

One latent ``f`` on the finest token grid is explained coarse to fine by one shared codebook: each scale
quantizes what the coarser scales left unexplained, taken down to its grid, and adds its codes back::

    f = quant_conv(encoder(occ))                   # (N, D, H, W), the finest token grid
    for k, grid in enumerate(grids):               # coarse first
        r_k = area(f - f_hat, grid)                # the residual at scale k's grid
        ids_k = Q(r_k)                             # (N, h_k, w_k) nearest codes of the shared codebook
        f_hat += phi_k(bicubic(e[ids_k], (H, W)))  # phi: VAR's 3x3 refinement, (1 - r) h + r conv(h)
    occ_logits = decoder(post_quant_conv(f_hat))

VAR's multi-scale quantizer (``models/quant.py``) and I2-World's intra-scene tokenizer follow this
scheme; the token grids are coarse first, like every tokenizer's here, so that the cascade forecaster
reads them as it reads the VQ-VAE-2's. Where we differ from VAR (docs/design-decisions.md, "The
residual tokenizer"): the quantizer is any registered kind, giving its own loss on each scale's residual,
and the gradient reaches the encoder through each scale's straight-through codes instead of VAR's one
straight-through sum, so that ``decode_codes`` of the per-scale codes is the training forward.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from ..config import ConfigError
from ..errors import InputError
from ..quantizers import Quantizer
from ..registry import register
from .autoencoder import VoxelAutoencoder, VoxelAutoencoderConfig
from .base import QuantizedScale, TokenScale
from .blocks import level_sizes

__all__ = ["ResidualVQVAE", "ResidualVQVAEConfig"]


@dataclass(kw_only=True)
class ResidualVQVAEConfig(VoxelAutoencoderConfig):
    """The VQ-VAE's stem and head, the token grids, the codebook and VAR's refinement."""

    num_levels: int = 3  # token scales when `grids` is not given: ceil-halvings of the finest grid
    grids: tuple[tuple[int, int], ...] | None = None  # explicit token grids, coarse first (VAR's patch_nums)
    codebook_size: int = 512  # V, of the shared codebook (or of each scale's)
    code_dim: int = 128  # D
    shared_codebook: bool = True  # VAR and I2-World share one codebook over all scales
    phi_ratio: float = 0.5  # VAR's quant_resi: the 3x3 refinement's share; 0 = no refinement

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.num_levels < 1:
            raise ConfigError(f"num_levels must be >= 1, got {self.num_levels}.")
        if not 0.0 <= self.phi_ratio <= 1.0:
            raise ConfigError(f"phi_ratio must lie in [0, 1] (VAR: 0.5), got {self.phi_ratio}.")
        if self.shared_codebook and isinstance(self.quantizer, tuple):
            raise ConfigError(
                "A shared codebook takes one quantizer spec, got one per scale: give one spec, "
                "or set shared_codebook: false for a codebook per scale."
            )
        base = self.base_grid
        grids = self.token_grids()
        if any(g[0] > base[0] or g[1] > base[1] or min(g) < 1 for g in grids):
            raise ConfigError(f"grids {grids} must each lie within the finest token grid {base}.")
        if any(a[0] > b[0] or a[1] > b[1] for a, b in itertools.pairwise(grids)):
            raise ConfigError(f"grids {grids} must go coarse first: each at least as large as the one before.")

    def token_grids(self) -> list[tuple[int, int]]:
        """The token grids, coarse first."""
        if self.grids is not None:
            return [tuple(g) for g in self.grids]
        return level_sizes(self.base_grid, self.num_levels)[::-1]

    def token_scales(self) -> tuple[TokenScale, ...]:
        V, D = self.codebook_size, self.code_dim
        return tuple(TokenScale(grid=g, codebook_size=V, code_dim=D) for g in self.token_grids())


class Phi(nn.Module):
    """VAR's refinement of an upsampled code map: ``(1 - r) h + r conv3x3(h)``."""

    def __init__(self, dim: int, ratio: float) -> None:
        super().__init__()
        self.ratio = ratio
        self.conv = nn.Conv2d(dim, dim, 3, padding=1)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h * (1 - self.ratio) + self.conv(h) * self.ratio  # not lerp: autocast gives conv(h) in bf16


def _resize(x: torch.Tensor, size: tuple[int, int], mode: str) -> torch.Tensor:
    """(N, D, h, w) -> (N, D, *size); unchanged at its own size, as VAR's finest scale."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=size, mode=mode, **({} if mode == "area" else {"align_corners": False}))


@register("tokenizer", "residual-vqvae")
class ResidualVQVAE(VoxelAutoencoder):
    """Residual quantization of one latent over scales, coarse to fine, with one shared codebook.

    >>> tokenizer = ResidualVQVAE(grid_size=(32, 32, 4), base_channels=32, z_channels=16, code_dim=16)
    >>> [t.shape[-2:] for t in tokenizer.encode(torch.randint(0, 18, (1, 1, 32, 32, 4)))]
    [torch.Size([2, 2]), torch.Size([4, 4]), torch.Size([8, 8])]
    """

    Config = ResidualVQVAEConfig
    cfg: ResidualVQVAEConfig

    def __init__(self, config: ResidualVQVAEConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg = self.cfg
        levels = len(self.scales)
        self.quant_conv = nn.Conv2d(cfg.z_channels, cfg.code_dim, 1)
        self.quantizers = nn.ModuleList(self.build_quantizer(k) for k in range(1 if cfg.shared_codebook else levels))
        refine = cfg.phi_ratio > 0
        self.phis = nn.ModuleList(Phi(cfg.code_dim, cfg.phi_ratio) if refine else nn.Identity() for _ in range(levels))
        self.post_quant_conv = nn.Conv2d(cfg.code_dim, cfg.z_channels, 1)

    def quantizer_of(self, k: int) -> Quantizer:
        """The quantizer of scale `k` (coarse first): the shared one, or the scale's own."""
        return self.quantizers[0 if self.cfg.shared_codebook else k]

    def expand(self, k: int, codes: torch.Tensor) -> torch.Tensor:
        """Scale `k`'s code map (N, D, h_k, w_k) -> its share of the latent, (N, D, H, W)."""
        return self.phis[k](_resize(codes, self.cfg.base_grid, "bicubic"))

    def quantize(self, occ: torch.Tensor) -> list[QuantizedScale]:
        f = self.quant_conv(self.encode_voxels(occ))  # (B*T, D, H, W)
        explained = torch.zeros_like(f)  # f_hat, without gradient: each residual's gradient goes to f alone
        out = []
        for k, scale in enumerate(self.scales):
            residual = _resize(f - explained, scale.grid, "area")  # (B*T, D, h_k, w_k)
            q = self.quantizer_of(k)(residual)
            with torch.no_grad():
                explained = explained + self.expand(k, q.quantized)
            out.append(QuantizedScale.of(q, residual, batch=occ.shape[0]))
        return out

    def decode_codes(self, codes: list[torch.Tensor]) -> torch.Tensor:
        if len(codes) != len(self.scales):
            raise InputError(f"Expected {len(self.scales)} code maps (coarse first), got {len(codes)}.")
        f_hat = sum(self.expand(k, rearrange(c, "b t d h w -> (b t) d h w")) for k, c in enumerate(codes))
        return self.decode_voxels(self.post_quant_conv(f_hat), codes[0].shape[0])

    def codebooks(self) -> list[torch.Tensor]:
        return [self.quantizer_of(k).codebook for k in range(len(self.scales))]
