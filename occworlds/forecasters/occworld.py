"""OccWorld's forecaster: ``PlanUAutoRegTransformer`` with its pose encoder and decoder.

Upstream: github.com/wzzheng/OccWorld ``model/transformer/PlanUtransformer.py`` and
``model/TransVQVAE.py`` (commit 1ee7f77), configured by ``config/train_occworld.py``: a U-Net over
the 50 x 50 token grid (50 -> 25 -> 12, channels 128 / 256 / 512) whose every level runs causal
temporal attention per pixel (6 layers) and a pose branch (2 layers: temporal attention over the
pose tokens, cross-attention to the frame's scene queries). 58,217,306 parameters with the pose
encoder and decoder; 72,385,578 with the VQ-VAE, as the official log.

Two streams run through it, as upstream: *queries* (codes plus the temporal embedding of frame t+1)
and *tokens* (codes plus that of frame t). Tokens go through the same convolutions but are only ever
keys and values; the last decoder level's tokens feed nothing, so we skip computing them.

State-dict names follow upstream; :func:`occworlds.convert.convert_occworld` maps the official
checkpoint (the attention layers' ModuleList indices become named modules, ``in_proj`` is split).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import nn

from ..config import ConfigError
from ..registry import register
from .base import Forecaster, ForecasterConfig, ForecastOutput, Guide, RolloutCache
from .blocks import (
    PoseDecoder,
    PoseEncoder,
    PoseLayer,
    TemporalLayer,
    UnetBlock,
    frame_rows,
    mlp,
    pad_to,
    per_frame,
    per_pixel,
)

__all__ = ["OFFICIAL_KEY_RULES", "OccWorldForecaster"]

# OccWorld's TransVQVAE state dict, less its VAE (``transformer``, ``pose_encoder``, ``pose_decoder``) ->
# this class's, first match only (occworlds.convert). Upstream's attention layers are ModuleLists
# ([attn, norm, ffn, norm] and [attn_t, norm, attn_s, norm, ffn, norm]); here they are named modules.
# nn.MultiheadAttention's packed in_proj is split afterwards (occworlds.convert.split_in_proj).
_TEMPORAL, _POSE = (
    r"^transformer\.(temporal_attentions_(?:en|de)\.\d+\.\d+)",
    r"^transformer\.(pose_attn_(?:en|de)\.\d+\.\d+)",
)
OFFICIAL_KEY_RULES: list[tuple[str, str]] = [
    (r"^pose_encoder\.pose_encoder\.", "pose_encoder."),
    (r"^pose_decoder\.pose_decoder\.", "pose_decoder."),
    *[(rf"{_TEMPORAL}\.{i}\.", rf"\1.{name}.") for i, name in enumerate(["mixer.attn", "norm1", "ffn", "norm2"])],
    *[
        (rf"{_POSE}\.{i}\.", rf"\1.{name}.")
        for i, name in enumerate(["mixer.attn", "norm1", "spatial_attn", "norm2", "ffn", "norm3"])
    ],
    (r"^transformer\.", ""),
]


@dataclass(kw_only=True)
class OccWorldForecasterConfig(ForecasterConfig):
    channels: tuple[int, ...] = (128, 256, 512)  # U-Net widths per level; the last is the middle block's
    temporal_layers: int = 6  # temporal attention layers per U-Net level
    pose_layers: int = 2  # pose layers per U-Net level

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.scales) != 1:
            raise ConfigError(
                f"The occworld forecaster forecasts one token scale; the tokenizer has {len(self.scales)}. "
                "Use the 'cascade' forecaster for a multi-scale tokenizer, or a single-scale tokenizer such as 'vqvae'."
            )
        if len(self.channels) < 2:
            raise ConfigError(
                f"channels needs two levels or more (U-Net levels, then the middle), got {self.channels}."
            )


@register("forecaster", "occworld")
class OccWorldForecaster(Forecaster):
    """OccWorld's U-Net autoregressive transformer with planning (PlanUAutoRegTransformer)."""

    Config = OccWorldForecasterConfig
    cfg: OccWorldForecasterConfig
    supports_cache = True
    sizes: ClassVar[dict[str, dict[str, Any]]] = {
        "tiny": {"channels": [16, 32, 64], "temporal_layers": 2, "pose_layers": 1, "num_heads": 4}
    }  # ~1 M

    def __init__(self, config: OccWorldForecasterConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg = self.cfg
        (scale,) = cfg.scales
        dim, (H, W) = scale.code_dim, scale.grid
        sizes = [(H, W)]
        for _ in cfg.channels[1:]:
            sizes.append((sizes[-1][0] // 2, sizes[-1][1] // 2))  # OccWorld: 50 -> 25 -> 12
        self.sizes = sizes
        mixer, heads = cfg.mixer, cfg.num_heads

        self.pose_encoder = PoseEncoder(dim, pose_dims=self.pose_dims)
        self.ego_proj = nn.Linear(dim, dim) if cfg.ego_conditioning else None
        self.temporal_embeddings = nn.Embedding(cfg.max_frames + 1, dim)
        self.pose_temporal_embeddings = nn.Embedding(cfg.max_frames + 1, dim)

        self.temporal_attentions_en, self.pose_attn_en = nn.ModuleList(), nn.ModuleList()
        self.encoders, self.downsamples, self.pose_en = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        pre = dim
        for ch, (h, w) in zip(cfg.channels[:-1], sizes[:-1]):
            self.temporal_attentions_en.append(
                nn.ModuleList(TemporalLayer(pre, mixer, heads) for _ in range(cfg.temporal_layers))
            )
            self.encoders.append(nn.Sequential(UnetBlock((h, w), pre, ch), UnetBlock((h, w), ch, ch)))
            self.downsamples.append(nn.Conv2d(ch, ch, 2, stride=2))
            self.pose_en.append(mlp(pre, ch))
            self.pose_attn_en.append(nn.ModuleList(PoseLayer(pre, mixer, heads) for _ in range(cfg.pose_layers)))
            pre = ch

        mid, (h, w) = cfg.channels[-1], sizes[-1]
        self.mid = nn.Sequential(UnetBlock((pre, h, w), pre, mid), UnetBlock((mid, h, w), mid, mid))
        self.pose_mid = mlp(pre, mid)
        pre = mid

        self.upsamples, self.temporal_attentions_de, self.decoders = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        self.pose_up, self.pose_attn_de, self.pose_de = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        for ch, (h, w) in zip(cfg.channels[-2::-1], sizes[-2::-1]):
            agg = 2 * ch  # upsampled features concatenated with the encoder skip
            self.upsamples.append(nn.ConvTranspose2d(pre, ch, 2, stride=2))
            self.temporal_attentions_de.append(
                nn.ModuleList(TemporalLayer(agg, mixer, heads) for _ in range(cfg.temporal_layers))
            )
            self.decoders.append(nn.Sequential(UnetBlock((agg, h, w), agg, ch), UnetBlock((ch, h, w), ch, ch)))
            self.pose_up.append(nn.Linear(pre, ch))
            self.pose_attn_de.append(nn.ModuleList(PoseLayer(agg, mixer, heads) for _ in range(cfg.pose_layers)))
            self.pose_de.append(mlp(agg, ch))
            pre = ch

        self.conv_out = nn.Conv2d(pre, scale.codebook_size, 3, padding=1)
        self.pose_out = nn.Linear(pre, dim)
        self.pose_decoder = PoseDecoder(dim, cfg.num_modes, pose_dims=self.pose_dims)

    def forward(
        self,
        codes: list[torch.Tensor],
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        *,
        guide: Guide | None = None,  # single scale: nothing to guide
        cache: RolloutCache | None = None,
    ) -> ForecastOutput:
        first = cache.position if cache is not None else 0  # absolute index of the first frame given
        (x,) = codes  # (B, T, C, H, W)
        T = x.shape[1]
        # Queries carry the embedding of the frame they predict (t + 1), tokens that of their own frame.
        te_now, te_next = frame_rows(self.temporal_embeddings, first, T)
        pte_now, pte_next = frame_rows(self.pose_temporal_embeddings, first, T)
        q, t = self.query_codes(x, rel_poses) + te_next[:, :, None, None], x + te_now[:, :, None, None]
        pose_tokens = self.pose_encoder(rel_poses, commands)  # (B, T, C)
        if self.ego_proj is not None:  # ForecasterConfig.ego_conditioning
            ego = self.ego_proj(pose_tokens)[..., None, None]  # (B, T, C, 1, 1)
            q, t = q + ego, t + ego
        pq, pt = pose_tokens + pte_next, pose_tokens + pte_now

        skips = []
        for level, encoder in enumerate(self.encoders):
            for layer in self.pose_attn_en[level]:
                pq = layer(pq, pt, q, cache)  # the scene queries of this level before their temporal attention
            pq, pt = self.pose_en[level](pq), self.pose_en[level](pt)
            q = per_pixel(self.temporal_attentions_en[level], q, t, cache=cache)
            q, t = per_frame(encoder, q), per_frame(encoder, t)
            skips.append((q, t, pq, pt))
            q, t = per_frame(self.downsamples[level], q), per_frame(self.downsamples[level], t)

        q, t = per_frame(self.mid, q), per_frame(self.mid, t)
        pq, pt = self.pose_mid(pq), self.pose_mid(pt)

        last = len(self.decoders) - 1
        for level, (skip_q, skip_t, skip_pq, skip_pt) in enumerate(reversed(skips)):
            size = skip_q.shape[-2:]
            q = torch.cat([pad_to(per_frame(self.upsamples[level], q), size), skip_q], dim=2)
            t = torch.cat([pad_to(per_frame(self.upsamples[level], t), size), skip_t], dim=2)
            q = per_pixel(self.temporal_attentions_de[level], q, t, cache=cache)
            pq = torch.cat([self.pose_up[level](pq), skip_pq], dim=-1)
            pt = torch.cat([self.pose_up[level](pt), skip_pt], dim=-1)
            for layer in self.pose_attn_de[level]:
                pq = layer(pq, pt, q, cache)  # here after the level's temporal attention, as upstream
            pq, pt = self.pose_de[level](pq), self.pose_de[level](pt)
            q = per_frame(self.decoders[level], q)
            if level != last:
                t = per_frame(self.decoders[level], t)

        logits = per_frame(self.conv_out, q)  # (B, T, V, H, W)
        poses = self.pose_decoder(self.pose_out(pq))  # (B, T, M, 2)
        return ForecastOutput([logits], poses, [poses])
