"""CascadeOcc's cascade of scale-specific autoregressive transformers (paper section 2.2, eq. 3-5).

Forecasting runs coarse (k = 3) to fine (k = 1). The transformer T_k of scale k takes its queries
from the scale's own temporal context, ``Q_k = Z_k W^Q``, and its keys and values from the augmented
context ``C_k`` (eq. 5), whose every element concatenates the frame's tokens with the coarser scale's
forecast for the next frame, upsampled: ``c_k^t = Concat(z_k^t, U(z^_{k+1}^{T+1}))``.

How the guidance enters (``guidance``):

- ``"value"`` (default), eq. 5 exactly: every key and value of a query carries the *same* guidance
  (that of the frame the query predicts). A term shared by all keys cancels in the softmax, so the
  guidance changes the attention output only through the values, by ``W_o W_V^g U(z^)``; we add that
  learned projection after each temporal attention. For plain attention this is the concatenation of
  eq. 5 computed without redundancy, and training and rollout see the same function.
- ``"context"``: the guidance of frame s+1 is concatenated to frame s's context element (the reading
  of eq. 5 with the guidance aligned per frame), so the mixer attends over it.

Each T_k is OccWorld's recipe at one resolution, without the U-Net: ``num_layers`` layers of causal
temporal attention per pixel (through the mixer) and spatial mixing (OccWorld's ``UnetBlock``), then
``pose_layers`` pose layers. The paper uses two layers per pathway. Every T_k estimates the ego
motion; the forecaster's trajectory is the finest scale's.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, ClassVar, Literal

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import InputError
from ..registry import register
from ..tokenizers.base import TokenScale
from .base import Forecaster, ForecasterConfig, ForecastOutput, Guide, RolloutCache
from .blocks import PoseDecoder, PoseEncoder, PoseLayer, TemporalLayer, UnetBlock, frame_rows, per_frame, per_pixel

__all__ = ["CascadeForecaster", "ScaleTransformer"]


@dataclass(kw_only=True)
class CascadeForecasterConfig(ForecasterConfig):
    base_width: int = 128  # width of the finest scale's transformer; doubles per coarser scale
    num_layers: int = 2  # token-pathway layers per scale (paper: two attention layers per pathway)
    pose_layers: int = 2  # pose-pathway layers per scale
    pose_dim: int = 128  # width of the pose tokens (OccWorld: 128)
    guidance: Literal["value", "context"] = "value"  # how the coarser forecast enters K and V (see above)

    def widths(self) -> list[int]:
        """Width of each scale's transformer, coarse first: OccWorld's U-Net widths at the same grids."""
        n = len(self.scales)
        return [self.base_width * 2 ** (n - 1 - k) for k in range(n)]


class ScaleTransformer(nn.Module):
    """T_k: the transformer of one scale, guided by the coarser scale's forecast (absent at the top)."""

    def __init__(self, scale: TokenScale, width: int, guide_dim: int | None, cfg: CascadeForecasterConfig) -> None:
        super().__init__()
        h, w = scale.grid
        self.guidance = cfg.guidance if guide_dim else None
        context_dim = width + guide_dim if self.guidance == "context" else width
        self.in_proj = nn.Conv2d(scale.code_dim, width, 1)
        self.temporal_embeddings = nn.Embedding(cfg.max_frames + 1, width)
        self.pose_temporal_embeddings = nn.Embedding(cfg.max_frames + 1, width)
        self.pose_in = nn.Linear(cfg.pose_dim, width)
        self.ego_proj = nn.Linear(cfg.pose_dim, width) if cfg.ego_conditioning else None
        self.temporal = nn.ModuleList(
            TemporalLayer(width, cfg.mixer, cfg.num_heads, context_dim) for _ in range(cfg.num_layers)
        )
        self.spatial = nn.ModuleList(UnetBlock((width, h, w), width, width) for _ in range(cfg.num_layers))
        if self.guidance == "value":  # W_o W_V^g of eq. 5: linear, no bias
            self.guide_proj = nn.ModuleList(nn.Conv2d(guide_dim, width, 1, bias=False) for _ in range(cfg.num_layers))
        self.pose_layers = nn.ModuleList(PoseLayer(width, cfg.mixer, cfg.num_heads) for _ in range(cfg.pose_layers))
        self.conv_out = nn.Conv2d(width, scale.codebook_size, 3, padding=1)
        self.pose_out = nn.Linear(width, cfg.pose_dim)

    def forward(
        self,
        codes: torch.Tensor,
        query_codes: torch.Tensor,
        pose_tokens: torch.Tensor,
        guidance: torch.Tensor | None,
        cache: RolloutCache | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """codes (B, T, D, h, w), the codes the queries read (:meth:`Forecaster.query_codes`), pose_tokens
        (B, T, P), guidance (B, T, D_g, h, w) for frames t+1 -> logits (B, T, V, h, w), pose features
        (B, T, P); with a cache, T new frames from ``cache.position``."""
        first, T = (cache.position if cache is not None else 0), codes.shape[1]
        x = per_frame(self.in_proj, codes)
        xq = x if query_codes is codes else per_frame(self.in_proj, query_codes)
        te_now, te_next = frame_rows(self.temporal_embeddings, first, T)
        pte_now, pte_next = frame_rows(self.pose_temporal_embeddings, first, T)
        q, t = xq + te_next[:, :, None, None], x + te_now[:, :, None, None]
        if self.ego_proj is not None:  # ForecasterConfig.ego_conditioning
            ego = self.ego_proj(pose_tokens)[..., None, None]  # (B, T, C, 1, 1)
            q, t = q + ego, t + ego
        for layer, (temporal, spatial) in enumerate(zip(self.temporal, self.spatial)):
            context = torch.cat([t, guidance], dim=2) if self.guidance == "context" else t
            extra = per_frame(self.guide_proj[layer], guidance) if self.guidance == "value" else None
            q = per_pixel([temporal], q, context, extra, cache)
            q, t = per_frame(spatial, q), per_frame(spatial, t)
        pose = self.pose_in(pose_tokens)
        pq, pt = pose + pte_next, pose + pte_now
        for layer in self.pose_layers:
            pq = layer(pq, pt, q, cache)
        return per_frame(self.conv_out, q), self.pose_out(pq)


@register("forecaster", "cascade")
class CascadeForecaster(Forecaster):
    """Coarse-to-fine cascade of scale-specific transformers (CascadeOcc section 2.2)."""

    Config = CascadeForecasterConfig
    cfg: CascadeForecasterConfig
    supports_cache = True
    sizes: ClassVar[dict[str, dict[str, Any]]] = {
        "tiny": {"base_width": 16, "pose_dim": 32, "num_heads": 4}
    }  # ~1 M parameters

    def __init__(self, config: CascadeForecasterConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg = self.cfg
        widths = cfg.widths()
        self.pose_encoder = PoseEncoder(cfg.pose_dim, pose_dims=self.pose_dims)
        self.transformers = nn.ModuleList(
            ScaleTransformer(scale, width, cfg.scales[k - 1].code_dim if k else None, cfg)
            for k, (scale, width) in enumerate(zip(cfg.scales, widths))
        )
        self.pose_decoder = PoseDecoder(cfg.pose_dim, cfg.num_modes, pose_dims=self.pose_dims)

    def forward(
        self,
        codes: list[torch.Tensor],
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        *,
        guide: Guide | None = None,
        cache: RolloutCache | None = None,
    ) -> ForecastOutput:
        if guide is None and len(self.scales) > 1:
            raise InputError(
                "The cascade forecaster needs guide(k, logits_k) -> codes of scale k for frames t+1, to guide "
                "scale k+1; WorldModel provides it (ground-truth codes in training, its own forecast in rollout)."
            )
        pose_tokens = self.pose_encoder(rel_poses, commands)  # (B, T, P)
        logits, poses = [], []
        guidance = None
        for k, (transformer, scale_codes) in enumerate(zip(self.transformers, codes)):  # coarse to fine
            if k:
                coarse = guide(k - 1, logits[-1])  # (B, T, D_{k+1}, h_{k+1}, w_{k+1}) for frames t+1
                upsample = partial(F.interpolate, size=self.scales[k].grid, mode="nearest")  # U of eq. 5
                guidance = per_frame(upsample, coarse)
            query_codes = self.query_codes(scale_codes, rel_poses)
            scale_logits, pose_features = transformer(scale_codes, query_codes, pose_tokens, guidance, cache)
            logits.append(scale_logits)
            poses.append(self.pose_decoder(pose_features))
        return ForecastOutput(logits, poses[-1], poses)
