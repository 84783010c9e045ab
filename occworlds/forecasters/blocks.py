"""Layers of the forecasters, after OccWorld's ``PlanUAutoRegTransformer`` and its pose modules.

Upstream: github.com/wzzheng/OccWorld ``model/transformer/{PlanUtransformer,pose_encoder,pose_decoder}.py``
(commit 1ee7f77). Every attention layer is post-norm (``x = LN(x + f(x))``); temporal attention goes
through a pluggable mixer built from a spec.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from ..config import build
from ..layers import Attention, Checkpointable, FeedForward
from .base import RolloutCache

__all__ = [
    "PoseDecoder",
    "PoseEncoder",
    "PoseLayer",
    "TemporalLayer",
    "UnetBlock",
    "frame_rows",
    "mlp",
    "pad_to",
    "per_frame",
    "per_pixel",
]


def per_frame(module: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """Apply a 2D module to every frame: (B, T, C, H, W) -> (B, T, C', H', W')."""
    B = x.shape[0]
    y = module(rearrange(x, "b t c h w -> (b t) c h w"))
    return rearrange(y, "(b t) c h w -> b t c h w", b=B)


def per_pixel(
    layers: Iterable[TemporalLayer],
    q: torch.Tensor,
    context: torch.Tensor,
    extra: torch.Tensor | None = None,
    cache: RolloutCache | None = None,
) -> torch.Tensor:
    """Temporal layers over every pixel's sequence: (B, T, C, H, W) queries and context."""
    B, _, _, H, W = q.shape
    to_seq = "b t c h w -> (b h w) t c"
    q, context = rearrange(q, to_seq), rearrange(context, to_seq)
    extra = None if extra is None else rearrange(extra, to_seq)
    for layer in layers:
        q = layer(q, context, extra, cache)
    return rearrange(q, "(b h w) t c -> b t c h w", b=B, h=H, w=W)


def frame_rows(table: nn.Embedding, first: int | torch.Tensor, frames: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A temporal embedding's rows (frames, C) for frames first .. first+frames-1, and for the frames
    they predict, one later: tokens carry their own frame's, queries the next one's (OccWorld).
    `first` may be a 0-d tensor (a static cache's position)."""
    rows = torch.arange(frames, device=table.weight.device) + first
    return table(rows), table(rows + 1)


def mlp(in_dim: int, out_dim: int) -> nn.Sequential:
    """Linear -> ReLU -> Linear -> ReLU, OccWorld's ``pose_en`` / ``pose_mid`` / ``pose_de``."""
    return nn.Sequential(nn.Linear(in_dim, out_dim), nn.ReLU(), nn.Linear(out_dim, out_dim), nn.ReLU())


def pad_to(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Zero-pad (or crop) the last two dims of `x` to `size`, splitting the difference as OccWorld (24 -> 25)."""
    dh, dw = size[0] - x.shape[-2], size[1] - x.shape[-1]
    return F.pad(x, (dw // 2, dw - dw // 2, dh // 2, dh - dh // 2))


class UnetBlock(Checkpointable):
    """LN -> conv3x3 -> ReLU -> conv3x3, plus a (1x1) shortcut, then ReLU.

    `norm_shape` is OccWorld's: ``(H, W)`` in the encoders (per-channel spatial LayerNorm),
    ``(C, H, W)`` in the middle and decoder blocks.
    """

    def __init__(self, norm_shape: tuple[int, ...], in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.ln = nn.LayerNorm(norm_shape)
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, padding=1)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1)
        self.shortcut = nn.Conv2d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv2(F.relu(self.conv1(self.ln(x))))
        return F.relu(h + self.shortcut(x))


class TemporalLayer(Checkpointable):
    """q = LN(q + mixer(q, context)); q = LN(q + FFN(q)): one of OccWorld's ``temporal_attentions``."""

    def __init__(self, dim: int, mixer: Mapping[str, Any], num_heads: int, context_dim: int | None = None) -> None:
        super().__init__()
        self.mixer = build("mixer", mixer, dim=dim, context_dim=context_dim or dim, num_heads=num_heads)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = FeedForward(dim, 4 * dim)
        self.norm2 = nn.LayerNorm(dim)

    def forward(
        self,
        q: torch.Tensor,
        context: torch.Tensor,
        extra: torch.Tensor | None = None,
        cache: RolloutCache | None = None,
    ) -> torch.Tensor:
        """(N, T, C) queries over (N, T, C_ctx) context; `extra` is added to the mixer output. With a
        cache the T frames are the new ones and the mixer sees the earlier frames through it."""
        mixed = self.mixer(q, context) if cache is None else self.mixer.step(q, context, cache.slot(self))
        if extra is not None:
            mixed = mixed + extra
        q = self.norm1(q + mixed)
        return self.norm2(q + self.ffn(q))


class PoseLayer(Checkpointable):
    """One of OccWorld's ``pose_attn`` layers, post-norm:

    1. temporal: pose queries attend to the pose tokens of frames <= t (through the mixer);
    2. spatial: each frame's pose query attends to that frame's scene queries (all h x w of them);
    3. feed-forward.
    """

    def __init__(self, dim: int, mixer: Mapping[str, Any], num_heads: int) -> None:
        super().__init__()
        self.mixer = build("mixer", mixer, dim=dim, context_dim=dim, num_heads=num_heads)
        self.norm1 = nn.LayerNorm(dim)
        self.spatial_attn = Attention(dim, num_heads)
        self.norm2 = nn.LayerNorm(dim)
        self.ffn = FeedForward(dim, 4 * dim)
        self.norm3 = nn.LayerNorm(dim)

    def forward(
        self,
        pose_q: torch.Tensor,
        pose_tokens: torch.Tensor,
        scene: torch.Tensor,
        cache: RolloutCache | None = None,
    ) -> torch.Tensor:
        """pose_q, pose_tokens (B, T, C); scene (B, T, C, h, w) -> (B, T, C); `cache` as in TemporalLayer."""
        B = pose_q.shape[0]
        mixed = (
            self.mixer(pose_q, pose_tokens) if cache is None else self.mixer.step(pose_q, pose_tokens, cache.slot(self))
        )
        pose_q = self.norm1(pose_q + mixed)
        q = rearrange(pose_q, "b t c -> (b t) 1 c")
        q = self.norm2(q + self.spatial_attn(q, rearrange(scene, "b t c h w -> (b t) (h w) c")))
        q = self.norm3(q + self.ffn(q))
        return rearrange(q, "(b t) 1 c -> b t c", b=B)


class PoseEncoder(nn.Sequential):
    """[ego step (pose_dims: 2 in OccWorld), command one-hot (3)] -> pose token: Linear -> ReLU -> Linear
    (OccWorld ``PoseEncoder``)."""

    def __init__(self, dim: int, num_commands: int = 3, pose_dims: int = 2) -> None:
        super().__init__(nn.Linear(pose_dims + num_commands, dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, rel_poses: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        return super().forward(torch.cat([rel_poses, commands], dim=-1).to(self[0].weight.dtype))


class PoseDecoder(nn.Sequential):
    """Pose feature -> the next ego step for each driving mode, (dx, dy) in OccWorld (``PoseDecoder``),
    (dx, dy, dyaw) with pose_dims 3: Linear -> ReLU -> Linear."""

    def __init__(self, dim: int, num_modes: int = 3, pose_dims: int = 2) -> None:
        super().__init__(nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, pose_dims * num_modes))
        self.num_modes, self.pose_dims = num_modes, pose_dims

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        """(..., C) -> (..., M, pose_dims)."""
        return rearrange(super().forward(x), "... (m p) -> ... m p", p=self.pose_dims)
