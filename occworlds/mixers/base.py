"""The temporal-mixer protocol: causal attention of each frame's query over a context sequence.

A mixer maps queries ``(N, T, dim)`` and a context ``(N, T, context_dim)`` (N is batch times pixels
for per-pixel scene attention, or the batch for the pose sequence) to ``(N, T, dim)``. It must be
causal: the output at frame t may depend on queries and context at frames <= t only. Residuals,
norms and feed-forward layers belong to the forecaster, not to the mixer.

For autoregressive rollout, :meth:`TemporalMixer.step` takes only the new frames and a cache (a dict
the mixer owns, :class:`~occworlds.rollout_cache.CacheSlot`) of what it needs of the earlier ones,
and returns the outputs of the new frames. The default keeps the whole history and reruns
:meth:`forward`, which is exact for any causal mixer; the built-in mixers cache their keys and
values instead, so that each frame is projected once.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import torch

from ..component import Component
from ..config import Config
from ..registry import register_base
from ..rollout_cache import CacheSlot

__all__ = ["MixerConfig", "TemporalMixer"]


@dataclass(kw_only=True)
class MixerConfig(Config):
    """Fields every temporal mixer has; the forecaster sets the structural widths."""

    dim: int  # query channels, set by the forecaster
    context_dim: int  # key/value channels, set by the forecaster
    num_heads: int  # attention heads, set by the forecaster (OccWorld: 8)


@register_base("mixer")
class TemporalMixer(Component, abc.ABC):
    """Base class of temporal mixers; see the module docstring."""

    Config = MixerConfig
    cfg: MixerConfig

    @abc.abstractmethod
    def forward(self, query: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """(N, T, dim) queries, (N, T, context_dim) context -> (N, T, dim), causal in T."""

    def step(self, query: torch.Tensor, context: torch.Tensor, cache: CacheSlot) -> torch.Tensor:
        """(N, n, dim) queries and (N, n, context_dim) context of n new frames from ``cache.position``
        -> (N, n, dim), given `cache`, which this method fills with what later steps need (empty on the
        first call; ``cache.extend`` appends frames to a tensor of it)."""
        queries, contexts = cache.extend("query", query, 1), cache.extend("context", context, 1)
        # forward is causal: the frames after these (a static cache's unwritten ones) change nothing here
        return self(queries, contexts).index_select(1, cache.positions(query.shape[1]))
