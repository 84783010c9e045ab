"""CascadeOcc's TimeMixer: a causal temporal pyramid with gated residual cross-attention (section 2.3).

Not the time-series TimeMixer of Wang et al. (ICLR 2024, "Decomposable Multiscale Mixing"), which
shares the name only: that one mixes seasonal and trend components with dense MLPs over the whole
window (and circular padding), none of which is causal.

Eq. 6-7 of the paper, for the query z of frame t::

    Z_coarse = H_causal(Z)                       two stacked Conv1d(kernel 2, stride 2), ReLU between
    z~ = Attn_self(z) + g_c (Attn(z, Z_coarse) - Attn_self(z)) + g_f (Attn(z, Z_fine) - Attn_self(z))

with ``Z_fine = Z`` the context itself, ``Attn_self`` the causal self-attention of the queries, and
learnable gates ``g = sigmoid(gate)``. Every path is causal:

- ``Attn_self`` and ``Attn(z, Z_fine)``: frame t sees frames <= t.
- ``Attn(z, Z_coarse)``: coarse step j summarises a block of 4 frames; frame t sees step j only if
  the block *ends* at or before t (the stride-2 blocks make "index j <= t / 4" leak up to 3 future
  frames). With ``coarse_padding="causal"`` (default, WaveNet-style) each conv is left-padded by one,
  so step j covers frames 4j-3 .. 4j; with ``"valid"`` step j covers 4j .. 4j+3. A frame with no
  finished coarse step gets ``Attn(z, Z_coarse) = Attn_self(z)``, i.e. no coarse gain.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from ..layers import Attention, causal_mask
from ..registry import register
from ..rollout_cache import CacheSlot
from .base import MixerConfig, TemporalMixer

__all__ = ["CausalPyramid", "TimeMixer"]


class CausalPyramid(nn.Module):
    """H_causal of eq. 6: two Conv1d(kernel 2, stride 2) with a ReLU between, 4x coarser in time."""

    def __init__(self, channels: int, padding: Literal["causal", "valid"] = "causal") -> None:
        super().__init__()
        self.padding = padding
        self.conv1 = nn.Conv1d(channels, channels, 2, stride=2)
        self.conv2 = nn.Conv1d(channels, channels, 2, stride=2)

    def _conv(self, conv: nn.Conv1d, x: torch.Tensor) -> torch.Tensor:
        if self.padding == "causal":
            x = F.pad(x, (1, 0))  # one step of left padding: a block ends on an even frame
        return conv(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, T, C) -> (N, T', C): T' = ceil(T / 4) when causal, floor(T / 4) when valid."""
        if x.shape[1] < (1 if self.padding == "causal" else 4):
            return x[:, :0]  # not one complete coarse step yet
        h = self._conv(self.conv1, rearrange(x, "n t c -> n c t"))
        h = self._conv(self.conv2, F.relu(h))
        return rearrange(h, "n c t -> n t c")

    def block_ends(self, steps: int, device: torch.device | None = None) -> torch.Tensor:
        """(steps,) the last input frame that each coarse step has seen."""
        j = torch.arange(steps, device=device)
        return 4 * j if self.padding == "causal" else 4 * j + 3


@dataclass(kw_only=True)
class TimeMixerConfig(MixerConfig):
    gate_init: float = 0.0  # initial logit of g_c and g_f: sigmoid(0) = 0.5 each
    coarse_padding: Literal["causal", "valid"] = "causal"  # how the pyramid's blocks align with frames


@register("mixer", "timemixer")
class TimeMixer(TemporalMixer):
    """Gated fusion of self-attention, coarse-pyramid and fine cross-attention (CascadeOcc eq. 6-7)."""

    Config = TimeMixerConfig
    cfg: TimeMixerConfig

    def __init__(self, config: TimeMixerConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg = self.cfg
        self.self_attn = Attention(cfg.dim, cfg.num_heads)
        self.fine_attn = Attention(cfg.dim, cfg.num_heads, cfg.context_dim)
        self.coarse_attn = Attention(cfg.dim, cfg.num_heads, cfg.context_dim)
        self.pyramid = CausalPyramid(cfg.context_dim, cfg.coarse_padding)
        self.gate_coarse = nn.Parameter(torch.tensor(float(cfg.gate_init)))
        self.gate_fine = nn.Parameter(torch.tensor(float(cfg.gate_init)))

    def forward(self, query: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        selves, fines = self.self_attn.project_context(query), self.fine_attn.project_context(context)
        return self._mix(query, selves, fines, self.pyramid(context), offset=0)

    def step(self, query: torch.Tensor, context: torch.Tensor, cache: CacheSlot) -> torch.Tensor:
        # Keys and values of the queries (self-attention) and of the context are cached; the pyramid is
        # recomputed over the cached context, a few frames of Conv1d per pixel.
        (sk, sv), (fk, fv) = self.self_attn.project_context(query), self.fine_attn.project_context(context)
        selves = cache.extend("self_keys", sk, 2), cache.extend("self_values", sv, 2)
        fines = cache.extend("fine_keys", fk, 2), cache.extend("fine_values", fv, 2)
        contexts = cache.extend("context", context, 1)
        return self._mix(query, selves, fines, self.pyramid(contexts), offset=cache.position)

    def _mix(
        self,
        query: torch.Tensor,
        selves: tuple[torch.Tensor, torch.Tensor],
        fines: tuple[torch.Tensor, torch.Tensor],
        coarse: torch.Tensor,
        offset: int | torch.Tensor,
    ) -> torch.Tensor:
        """Eq. 7 for queries (N, n, C) at frames offset .. offset + n - 1, over the projected keys and
        values of the queries and the context of frames 0 .. offset + n - 1 (and, in a static cache, of
        frames not yet written, which the causal mask hides) and the coarse steps (N, T', C)."""
        n, device = query.shape[1], query.device
        frames = selves[0].shape[2]
        causal = causal_mask(n, frames, offset=offset, device=device)
        attn_self = self.self_attn.attend(query, *selves, causal)  # (N, n, C)
        attn_fine = self.fine_attn.attend(query, *fines, causal)
        positions = torch.arange(n, device=device) + offset
        allowed = self.pyramid.block_ends(coarse.shape[1], device)[None, :] <= positions[:, None]
        has_coarse = allowed.any(1)[None, :, None]  # (1, n, 1)
        if coarse.shape[1]:
            # Rows without a finished block attend to everything here and are replaced below, so that
            # the softmax never sees an all-masked row. No branch on the mask's values: a compiled step
            # takes the same path at every frame.
            attn_coarse = self.coarse_attn(query, coarse, allowed | ~allowed.any(1, keepdim=True))
            attn_coarse = torch.where(has_coarse, attn_coarse, attn_self)
        else:
            attn_coarse = attn_self
        g_c, g_f = torch.sigmoid(self.gate_coarse), torch.sigmoid(self.gate_fine)
        return attn_self + g_c * (attn_coarse - attn_self) + g_f * (attn_fine - attn_self)
