"""OccWorld's temporal mixing: causal cross-attention from each frame's query to the context.

``PlanUAutoRegTransformer`` (OccWorld ``model/transformer/PlanUtransformer.py``): the query of frame t
attends to the token sequence of frames 0..t through ``nn.MultiheadAttention`` with a causal mask.
"""

from __future__ import annotations

import torch

from ..layers import Attention, causal_mask
from ..registry import register
from ..rollout_cache import CacheSlot
from .base import TemporalMixer

__all__ = ["PlainMixer"]


@register("mixer", "plain")
class PlainMixer(TemporalMixer):
    """Causal multi-head attention of every frame's query over the context up to that frame."""

    def __init__(self, config: TemporalMixer.Config | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        self.attn = Attention(self.cfg.dim, self.cfg.num_heads, self.cfg.context_dim)

    def forward(self, query: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        T = query.shape[1]
        return self.attn(query, context, causal_mask(T, context.shape[1], device=query.device))

    def step(self, query: torch.Tensor, context: torch.Tensor, cache: CacheSlot) -> torch.Tensor:
        new_keys, new_values = self.attn.project_context(context)
        keys, values = cache.extend("keys", new_keys, 2), cache.extend("values", new_values, 2)
        mask = causal_mask(query.shape[1], keys.shape[2], offset=cache.position, device=query.device)
        return self.attn.attend(query, keys, values, mask)
