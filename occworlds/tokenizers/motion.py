"""A motion-separated tokenizer in the spirit of Occ-LLM's MS-VAE (Xu et al. 2025, arXiv 2502.06419).

Dynamic voxels (vehicles, riders, pedestrians) and the static scene are encoded apart, each by its own
VQ-VAE with its own codebook, into two token grids of the same size::

    tokens = tokenizer.encode(occ)      # [static (B, T, h, w), dynamic (B, T, h, w)]

The static branch sees the scene with every dynamic voxel set free, the dynamic branch the dynamic
voxels alone. Decoding mixes the two as one distribution over all classes: a voxel holds dynamic class
c with the dynamic branch's probability q(c), and static class (or free) c with q(free) r(c), r the
static branch's; the logits are these log-probabilities, so the stage-1 loss trains both branches
through one reconstruction. The static grid goes first, so that a cascade forecaster predicts where the
road and buildings are before what moves on them; any forecaster of two scales reads it (``cascade``,
``llama``). Choices of ours are listed in docs/design-decisions.md, "The motion-separated tokenizer".
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, ClassVar

import torch

from ..config import ConfigError
from ..errors import InputError
from ..registry import register
from .autoencoder import VoxelAutoencoder
from .base import QuantizedScale, Tokenizer, TokenScale
from .vqvae import VQVAE, VQVAEConfig

__all__ = ["DynamicStaticVQVAE", "DynamicStaticVQVAEConfig"]

# Occ3D-nuScenes ids of the classes that move: bicycle, bus, car, construction vehicle, motorcycle,
# pedestrian, trailer, truck. Barriers and traffic cones are nuScenes "movable objects" that stand still.
OCC3D_DYNAMIC = (2, 3, 4, 5, 6, 7, 9, 10)


@dataclass(kw_only=True)
class DynamicStaticVQVAEConfig(VQVAEConfig):
    """Both branches are VQ-VAEs of these fields; the dynamic one may have a codebook of its own size."""

    dynamic_classes: tuple[int, ...] = OCC3D_DYNAMIC
    dynamic_codebook_size: int | None = None  # V of the dynamic branch; None: codebook_size

    def __post_init__(self) -> None:
        super().__post_init__()
        bad = [c for c in self.dynamic_classes if not 0 <= c < self.num_classes or c == self.free_class]
        if bad or not self.dynamic_classes:
            raise ConfigError(
                f"dynamic_classes {self.dynamic_classes} must be non-empty class ids below num_classes "
                f"{self.num_classes}, free ({self.free_class}) excluded; {bad} are not."
            )

    def token_scales(self) -> tuple[TokenScale, ...]:
        dynamic = self.dynamic_codebook_size or self.codebook_size
        return (
            TokenScale(grid=self.base_grid, codebook_size=self.codebook_size, code_dim=self.code_dim),
            TokenScale(grid=self.base_grid, codebook_size=dynamic, code_dim=self.code_dim),
        )

    def branch(self, k: int) -> VQVAEConfig:
        """The VQ-VAE config of branch `k` (0 static, 1 dynamic)."""
        own = {f.name for f in fields(VQVAEConfig)}
        values = {name: value for name, value in self.to_dict().items() if name in own}
        values.update(codebook_size=self.token_scales()[k].codebook_size, quantizer=self.quantizer_specs()[k])
        return VQVAEConfig.from_dict(values, owner=f"{type(self).__qualname__} branch {k}")


@register("tokenizer", "dynamic-static-vqvae")
class DynamicStaticVQVAE(Tokenizer):
    """Two VQ-VAEs, one for the static scene and one for what moves, decoded as one class distribution.

    >>> tokenizer = DynamicStaticVQVAE(grid_size=(32, 32, 4), base_channels=32, z_channels=16, code_dim=16)
    >>> [tuple(t.shape) for t in tokenizer.encode(torch.randint(0, 18, (1, 2, 32, 32, 4)))]
    [(1, 2, 8, 8), (1, 2, 8, 8)]
    """

    Config = DynamicStaticVQVAEConfig
    cfg: DynamicStaticVQVAEConfig
    sizes: ClassVar[dict[str, dict[str, Any]]] = VoxelAutoencoder.sizes

    def __init__(self, config: DynamicStaticVQVAEConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        self.static = VQVAE(self.cfg.branch(0))
        self.dynamic = VQVAE(self.cfg.branch(1))
        is_dynamic = torch.zeros(self.cfg.num_classes, dtype=torch.bool)
        is_dynamic[list(self.cfg.dynamic_classes)] = True
        self.register_buffer("is_dynamic", is_dynamic, persistent=False)  # (K,)
        self.register_buffer(
            "dynamic_or_free",
            is_dynamic.clone().index_fill_(0, torch.tensor(self.cfg.free_class), True),
            persistent=False,
        )

    def split(self, occ: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T, X, Y, Z) ids -> the static scene (dynamic voxels free) and the dynamic voxels alone."""
        moving = self.is_dynamic[occ.long()]
        free = torch.full_like(occ, self.cfg.free_class)
        return torch.where(moving, free, occ), torch.where(moving, occ, free)

    def quantize(self, occ: torch.Tensor) -> list[QuantizedScale]:
        static, dynamic = self.split(occ)
        return [*self.static.quantize(static), *self.dynamic.quantize(dynamic)]

    def decode_codes(self, codes: list[torch.Tensor]) -> torch.Tensor:
        if len(codes) != 2:
            raise InputError(f"Expected 2 code maps (static, dynamic), got {len(codes)}.")
        static, dynamic = self.static.decode_codes(codes[:1]).float(), self.dynamic.decode_codes(codes[1:]).float()
        never, free = torch.finfo(torch.float32).min, self.cfg.free_class
        q = dynamic.masked_fill(~self.dynamic_or_free, never).log_softmax(-1)  # over the dynamic classes and free
        r = static.masked_fill(self.is_dynamic, never).log_softmax(-1)  # over the static classes and free
        return torch.where(self.is_dynamic, q, q[..., free : free + 1] + r)  # (B, T, X, Y, Z, K) log p

    def codebooks(self) -> list[torch.Tensor]:
        return [*self.static.codebooks(), *self.dynamic.codebooks()]
