"""A gated, dilated causal convolution over time (WaveNet: van den Oord et al., 2016) as a temporal mixer.

Where attention weighs every past frame by content, this mixer reads a fixed window of the past
through a stack of causal convolutions whose dilation doubles per layer (receptive field
``kernel_size ** num_layers`` frames, 8 by default), each with WaveNet's gated activation
``tanh(W_f h) * sigmoid(W_g h)`` and a residual connection. Left padding keeps it causal.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

import occworlds
from occworlds.mixers import MixerConfig, TemporalMixer

__all__ = ["GatedConvMixer"]


@dataclass(kw_only=True)
class GatedConvConfig(MixerConfig):
    num_layers: int = 3  # dilations 1, 2, 4, ...
    kernel_size: int = 2


class GatedCausalConv(nn.Module):
    """One residual layer: a gated dilated convolution over T, padded on the left only."""

    def __init__(self, channels: int, kernel_size: int, dilation: int) -> None:
        super().__init__()
        self.pad = (kernel_size - 1) * dilation
        self.conv = nn.Conv1d(channels, 2 * channels, kernel_size, dilation=dilation)  # filter and gate
        self.out = nn.Conv1d(channels, channels, 1)

    def forward(self, h: torch.Tensor) -> torch.Tensor:  # (N, C, T)
        filtered, gate = self.conv(F.pad(h, (self.pad, 0))).chunk(2, dim=1)
        return h + self.out(torch.tanh(filtered) * torch.sigmoid(gate))


@occworlds.register("mixer", "wavenet:gated-conv")
class GatedConvMixer(TemporalMixer):
    """The context through causal gated convolutions, added to the projected query.

    >>> mixer = GatedConvMixer(dim=16, context_dim=24, num_heads=2)
    >>> mixer(torch.randn(3, 5, 16), torch.randn(3, 5, 24)).shape
    torch.Size([3, 5, 16])
    """

    Config = GatedConvConfig
    cfg: GatedConvConfig

    def __init__(self, config: GatedConvConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg = self.cfg
        self.context_in = nn.Linear(cfg.context_dim, cfg.dim)
        self.layers = nn.ModuleList(
            GatedCausalConv(cfg.dim, cfg.kernel_size, cfg.kernel_size**i) for i in range(cfg.num_layers)
        )
        self.query_in = nn.Linear(cfg.dim, cfg.dim)
        self.out = nn.Linear(cfg.dim, cfg.dim)

    def forward(self, query: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        h = rearrange(self.context_in(context), "n t c -> n c t")
        for layer in self.layers:
            h = layer(h)
        return self.out(rearrange(h, "n c t -> n t c") + self.query_in(query))  # (N, T, dim)
