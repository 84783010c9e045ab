"""The temporal-mixer protocol: causal attention of each frame's query over a context sequence.

A mixer maps queries ``(N, T, dim)`` and a context ``(N, T, context_dim)`` (N is batch times pixels
for per-pixel scene attention, or the batch for the pose sequence) to ``(N, T, dim)``. It must be
causal: the output at frame t may depend on queries and context at frames <= t only. Residuals,
norms and feed-forward layers belong to the forecaster, not to the mixer.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import torch

from ..component import Component
from ..config import Config

__all__ = ["MixerConfig", "TemporalMixer"]


@dataclass(kw_only=True)
class MixerConfig(Config):
    dim: int  # query channels, set by the forecaster
    context_dim: int  # key/value channels, set by the forecaster
    num_heads: int  # attention heads, set by the forecaster (OccWorld: 8)


class TemporalMixer(Component, abc.ABC):
    """Base class of temporal mixers; see the module docstring."""

    Config = MixerConfig
    cfg: MixerConfig

    @abc.abstractmethod
    def forward(self, query: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """(N, T, dim) queries, (N, T, context_dim) context -> (N, T, dim), causal in T."""
