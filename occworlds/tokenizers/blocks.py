"""Convolutional blocks of the scene tokenizers.

They follow OccWorld's ``model/VAE/vae_2d_resnet.py`` (itself adapted from taming-transformers,
``taming/modules/diffusionmodules/model.py``) layer for layer, and keep its parameter names
(``norm1``, ``nin_shortcut``, ``mid.attn_1`` ...) so that official weights map one to one.
"""

from __future__ import annotations

import itertools

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from ..layers import Checkpointable
from ..precision import is_exact_arithmetic

__all__ = [
    "AttnBlock",
    "Decoder2D",
    "Downsample",
    "Encoder2D",
    "FoldedClassEmbedding",
    "ResnetBlock",
    "Upsample",
    "level_sizes",
    "swish",
]


def group_norm(channels: int) -> nn.GroupNorm:
    """OccWorld's ``Normalize``: 32 groups (C // 4 for C <= 32), eps 1e-6."""
    return nn.GroupNorm(32 if channels > 32 else channels // 4, channels, eps=1e-6)


def swish(x: torch.Tensor) -> torch.Tensor:
    """OccWorld's ``nonlinearity``, ``x * sigmoid(x)``: ``F.silu``, the same function fused, unless
    :func:`~occworlds.precision.exact_arithmetic` asks for the official formula."""
    return x * torch.sigmoid(x) if is_exact_arithmetic() else F.silu(x)


def level_sizes(size: tuple[int, int], levels: int) -> list[tuple[int, int]]:
    """Spatial size at each level of a stride-2 pyramid, finest first: ceil-halving, as a 3x3/2 conv does."""
    sizes = [tuple(size)]
    for _ in range(levels - 1):
        h, w = sizes[-1]
        sizes.append(((h + 1) // 2, (w + 1) // 2))
    return sizes  # type: ignore[return-value]


class ResnetBlock(nn.Module):
    """norm -> swish -> conv3x3 -> norm -> swish -> dropout -> conv3x3, plus a (1x1) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm1 = group_norm(in_channels)
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, padding=1)
        self.norm2 = group_norm(out_channels)
        self.dropout = nn.Dropout(dropout)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1)
        self.nin_shortcut = nn.Conv2d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv1(swish(self.norm1(x)))
        h = self.conv2(self.dropout(swish(self.norm2(h))))
        return self.nin_shortcut(x) + h


class AttnBlock(nn.Module):
    """Single-head self-attention over all h x w positions, with 1x1 q/k/v/proj_out convs and a residual."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm = group_norm(channels)
        self.q = nn.Conv2d(channels, channels, 1)
        self.k = nn.Conv2d(channels, channels, 1)
        self.v = nn.Conv2d(channels, channels, 1)
        self.proj_out = nn.Conv2d(channels, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.norm(x)
        height = x.shape[2]
        if is_exact_arithmetic():  # OccWorld's (taming's) formula and operation order
            q, k, v = (rearrange(f(h), "n c h w -> n c (h w)") for f in (self.q, self.k, self.v))
            weights = torch.bmm(q.permute(0, 2, 1), k) * int(q.shape[1]) ** (-0.5)  # (N, hw_q, hw_k)
            out = torch.bmm(v, F.softmax(weights, dim=2).permute(0, 2, 1))  # (N, C, hw_q)
            return x + self.proj_out(rearrange(out, "n c (h w) -> n c h w", h=height))
        # Contiguous: the CPU's fused kernel needs the channels at stride 1; from the decoder's (N, C, H, W)
        # convolutions they are not, and SDPA falls back to its unfused path, 1.6x slower (docs/performance.md).
        q, k, v = (rearrange(f(h), "n c h w -> n 1 (h w) c").contiguous() for f in (self.q, self.k, self.v))
        out = F.scaled_dot_product_attention(q, k, v)  # softmax(q k^T / sqrt(C)) v
        return x + self.proj_out(rearrange(out, "n 1 (h w) c -> n c h w", h=height))


class Downsample(nn.Module):
    """3x3 convolution with stride 2 and padding 1: n -> ceil(n / 2)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class Upsample(nn.Module):
    """Nearest upsampling to an exact size, then a 3x3 convolution.

    OccWorld upsamples x2 and pads to the skip size; resizing straight to the target is the same for
    even sizes and also handles odd ones (13 -> 25) without a pad/crop rule.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        return self.conv(F.interpolate(x, size=size, mode="nearest"))


class _Level(Checkpointable):
    """One resolution of an encoder or decoder: ResNet blocks, optional attention after each."""

    def __init__(self, channels: list[int], attention: bool, dropout: float) -> None:
        super().__init__()
        self.block = nn.ModuleList(ResnetBlock(c_in, c_out, dropout) for c_in, c_out in itertools.pairwise(channels))
        self.attn = nn.ModuleList(AttnBlock(c) for c in channels[1:]) if attention else nn.ModuleList()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, block in enumerate(self.block):
            x = block(x)
            if len(self.attn):
                x = self.attn[i](x)
        return x


class _Mid(Checkpointable):
    def __init__(self, channels: int, dropout: float) -> None:
        super().__init__()
        self.block_1 = ResnetBlock(channels, channels, dropout)
        self.attn_1 = AttnBlock(channels)
        self.block_2 = ResnetBlock(channels, channels, dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block_2(self.attn_1(self.block_1(x)))


class Encoder2D(nn.Module):
    """OccWorld's ``Encoder2D``: conv_in, ResNet levels downsampled by 2 between them, mid, conv_out.

    With the defaults (ch 64, ch_mult (1, 2, 4), 2 blocks, attention at the last level) a 200 x 200
    input becomes a 50 x 50 map of `z_channels`. Not a U-Net: no features are passed to the decoder.
    """

    def __init__(
        self,
        in_channels: int,
        *,
        ch: int = 64,
        ch_mult: tuple[int, ...] = (1, 2, 4),
        num_res_blocks: int = 2,
        attn_levels: tuple[int, ...] = (2,),
        z_channels: int = 128,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.conv_in = nn.Conv2d(in_channels, ch, 3, padding=1)
        widths = [ch] + [ch * m for m in ch_mult]
        self.down = nn.ModuleList()
        for i, width in enumerate(widths[1:]):
            level = _Level([widths[i]] + [width] * num_res_blocks, i in attn_levels, dropout)
            if i != len(ch_mult) - 1:
                level.downsample = Downsample(width)
            self.down.append(level)
        self.mid = _Mid(widths[-1], dropout)
        self.norm_out = group_norm(widths[-1])
        self.conv_out = nn.Conv2d(widths[-1], z_channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (N, C_in, X, Y) -> (N, z, X / 4, Y / 4)
        h = self.conv_in(x)
        for level in self.down:
            h = level(h)
            if hasattr(level, "downsample"):
                h = level.downsample(h)
        h = self.mid(h)
        return self.conv_out(swish(self.norm_out(h)))


class Decoder2D(nn.Module):
    """OccWorld's ``Decoder2D``: the encoder mirrored, num_res_blocks per level (not taming's + 1)."""

    def __init__(
        self,
        out_channels: int,
        *,
        ch: int = 64,
        ch_mult: tuple[int, ...] = (1, 2, 4),
        num_res_blocks: int = 2,
        attn_levels: tuple[int, ...] = (2,),
        z_channels: int = 128,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        widths = [ch * m for m in ch_mult]
        self.conv_in = nn.Conv2d(z_channels, widths[-1], 3, padding=1)
        self.mid = _Mid(widths[-1], dropout)
        levels = []
        block_in = widths[-1]
        for i in reversed(range(len(ch_mult))):
            level = _Level([block_in] + [widths[i]] * num_res_blocks, i in attn_levels, dropout)
            if i != 0:
                level.upsample = Upsample(widths[i])
            levels.insert(0, level)
            block_in = widths[i]
        self.up = nn.ModuleList(levels)  # indexed by level, finest first, as OccWorld's `up`
        self.norm_out = group_norm(widths[0])
        self.conv_out = nn.Conv2d(widths[0], out_channels, 3, padding=1)

    def forward(self, z: torch.Tensor, sizes: list[tuple[int, int]]) -> torch.Tensor:
        """`sizes`: the spatial size of every level, finest first (see :func:`level_sizes`)."""
        h = self.mid(self.conv_in(z))
        for i in reversed(range(len(self.up))):
            h = self.up[i](h)
            if i != 0:
                h = self.up[i].upsample(h, sizes[i - 1])
        return self.conv_out(swish(self.norm_out(h)))


class FoldedClassEmbedding(nn.Embedding):
    """Class embedding with the height folded into channels, and the weight-tied output head.

    ``(B, T, X, Y, Z)`` ids become ``(B*T, Z*E, X, Y)`` features with channel index ``z*E + e``
    (height-major, embedding-minor, as OccWorld's ``VAERes2D.forward_encoder``); decoder features of
    the same layout become class logits by a product with the embedding matrix (no bias).
    """

    def fold(self, occ: torch.Tensor) -> torch.Tensor:
        B, T, X, Y, Z = occ.shape
        x = self(occ.long())  # (B, T, X, Y, Z, E)
        # A permuted view, as OccWorld's: the encoder then runs in channels-last memory layout. That
        # layout matters numerically: PyTorch's channels-last GroupNorm on CPU accumulates in float32
        # (about 1e-3 absolute error on unit-scale features, against 1e-6 for the NCHW kernel), and the
        # official outputs, including which code wins a close call, carry that error.
        return x.reshape(B * T, X, Y, Z * self.embedding_dim).permute(0, 3, 1, 2)

    def logits(self, features: torch.Tensor, batch: int) -> torch.Tensor:
        """(B*T, Z*E, X, Y) -> class logits (B, T, X, Y, Z, K)."""
        h = rearrange(features, "(b t) (z e) x y -> b t x y z e", b=batch, e=self.embedding_dim)
        return h @ self.weight.t()
