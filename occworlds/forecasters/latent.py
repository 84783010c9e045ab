"""A continuous-latent forecaster in the manner of DOME and OccFM: next-frame latents drawn by a DiT.

DOME (Gu et al. 2024) and OccFM forecast occupancy in a continuous latent space with a diffusion or
flow-matching transformer conditioned on the past and on the ego trajectory. Here the latent is the
frozen tokenizer's continuous encoder output (the vectors it quantizes), so the family shares the
tokenizers, the rollout and the metrics of the token rows, and differs from them in its forecaster
alone. Two parts:

- a **context encoder**, causal in time: every token of frame t attends to the same token of frames
  <= t (OccWorld's temporal layers, through any temporal mixer and its rollout cache), then to the
  other tokens of its frame. Its features at frame t, and a planning head on them, describe frame t+1;
- a **denoiser** (DiT, Peebles & Xie 2023: adaLN-Zero blocks over the frame's tokens), which turns
  noise into frame t+1's latent, given the context features of frame t and, through adaLN, the
  noise level and frame t's pose token (its ego step to frame t+1 and its command: the trajectory
  conditioning of DOME).

Training regresses the denoiser's target at a random noise level (:meth:`LatentForecaster.denoising_loss`);
``forward`` samples frame t+1's latent with the scheduler's sampler, which the world model reads
as code logits (every code's affinity to it, :meth:`Tokenizer.code_affinities`). Noise schedules and
samplers come from ``diffusers`` (:mod:`occworlds.forecasters.noise`). What this leaves of DOME's
design is listed in docs/design-decisions.md, "The latent forecaster".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import torch
from einops import rearrange
from torch import nn

from ..config import ConfigError
from ..layers import Attention, FeedForward
from ..registry import register
from .base import Forecaster, ForecasterConfig, ForecastOutput, Guide, RolloutCache
from .blocks import PoseDecoder, PoseEncoder, TemporalLayer, frame_rows, mlp, per_pixel
from .noise import SCHEDULERS, NoiseSchedule

__all__ = ["LatentForecaster", "LatentForecasterConfig"]


@dataclass(kw_only=True)
class LatentForecasterConfig(ForecasterConfig):
    """The context encoder's and the denoiser's shape, and the noise schedule, besides every forecaster's fields."""

    width: int = 256
    context_layers: int = 4  # each: temporal attention per token, then spatial attention per frame
    denoiser_layers: int = 6  # DiT blocks over the tokens of the frame being drawn
    scheduler: str = "flow-euler"  # one of occworlds.forecasters.noise.SCHEDULERS
    scheduler_options: dict[str, Any] = field(default_factory=dict)  # the diffusers scheduler's own fields
    timestep_sampling: Literal["uniform", "logit-normal"] = "uniform"  # training noise levels (flow matching)
    sampling_steps: int = 10
    # The spread of the starting noise when forecasting: 0 integrates from the prior's mean, a
    # deterministic forecast (as argmax tokens are); 1 samples from the model.
    sample_temperature: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.scales) != 1:
            raise ConfigError(
                f"The latent forecaster draws one latent grid; the tokenizer has {len(self.scales)} scales. "
                "Use a single-scale tokenizer such as 'vqvae'."
            )
        if self.width % self.num_heads:
            raise ConfigError(f"width {self.width} must be a multiple of num_heads {self.num_heads}.")
        if self.scheduler not in SCHEDULERS:
            raise ConfigError(f"Unknown scheduler {self.scheduler!r}; choose one of {sorted(SCHEDULERS)}.")
        if self.sampling_steps < 1 or self.sample_temperature < 0:
            raise ConfigError(
                f"sampling_steps must be >= 1 and sample_temperature >= 0, got {self.sampling_steps} "
                f"and {self.sample_temperature}."
            )


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """DiT's adaLN: (N, L, C) tokens, (N, C) shift and scale."""
    return x * (1 + scale[:, None]) + shift[:, None]


class DiTBlock(nn.Module):
    """Self-attention and an MLP, each pre-normed, modulated and gated by the condition (adaLN-Zero)."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(dim, num_heads)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = FeedForward(dim, 4 * dim)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))
        nn.init.zeros_(self.ada[1].weight)  # adaLN-Zero: every block starts as the identity
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """(N, L, C) tokens, (N, C) condition."""
        shift1, scale1, gate1, shift2, scale2, gate2 = self.ada(cond).chunk(6, dim=-1)
        h = modulate(self.norm1(x), shift1, scale1)
        x = x + gate1[:, None] * self.attn(h, h)
        return x + gate2[:, None] * self.mlp(modulate(self.norm2(x), shift2, scale2))


class SpatialBlock(nn.Module):
    """Pre-norm self-attention over one frame's tokens and an MLP: the context encoder's spatial layer."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.norm1, self.attn = nn.LayerNorm(dim), Attention(dim, num_heads)
        self.norm2, self.mlp = nn.LayerNorm(dim), FeedForward(dim, 4 * dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, L, C) -> (N, L, C)."""
        h = self.norm1(x)
        x = x + self.attn(h, h)
        return x + self.mlp(self.norm2(x))


class TimestepEmbedding(nn.Module):
    """A noise level (N,) in [0, num_train_timesteps] -> (N, dim): DiT's sinusoidal features and an MLP."""

    def __init__(self, dim: int, frequencies: int = 256) -> None:
        super().__init__()
        self.frequencies = frequencies
        self.mlp = nn.Sequential(nn.Linear(frequencies, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.frequencies // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / half)
        angles = t.float()[:, None] * freqs[None]
        return self.mlp(torch.cat([angles.cos(), angles.sin()], dim=-1).to(self.mlp[0].weight.dtype))


@register("forecaster", "latent-dit")
class LatentForecaster(Forecaster):
    """Continuous next-frame latents drawn by a DiT denoiser from a causal context (DOME / OccFM-style)."""

    Config = LatentForecasterConfig
    cfg: LatentForecasterConfig
    supports_cache = True
    predicts_latents = True
    sizes: ClassVar[dict[str, dict[str, Any]]] = {
        "tiny": {"width": 64, "context_layers": 2, "denoiser_layers": 2, "num_heads": 4}
    }  # ~0.5 M

    def __init__(self, config: LatentForecasterConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg = self.cfg
        (scale,) = cfg.scales
        dim, width, heads = scale.code_dim, cfg.width, cfg.num_heads
        tokens = scale.grid[0] * scale.grid[1]
        self.schedule = NoiseSchedule(cfg.scheduler, cfg.scheduler_options, cfg.timestep_sampling)
        # The latent's per-channel shift and scale, measured on the first training batch (as latent
        # diffusion's scale factor), so that the denoiser sees unit-variance latents whatever the codebook's norm.
        self.register_buffer("latent_shift", torch.zeros(dim))
        self.register_buffer("latent_scale", torch.ones(dim))
        self.register_buffer("calibrated", torch.tensor(False))

        self.code_in = nn.Linear(dim, width)
        self.positions = nn.Parameter(torch.zeros(1, tokens, width))
        nn.init.trunc_normal_(self.positions, std=0.02)
        self.temporal_embeddings = nn.Embedding(cfg.max_frames + 1, width)
        self.pose_encoder = PoseEncoder(width, pose_dims=self.pose_dims)
        self.temporal = nn.ModuleList(TemporalLayer(width, cfg.mixer, heads) for _ in range(cfg.context_layers))
        self.spatial = nn.ModuleList(SpatialBlock(width, heads) for _ in range(cfg.context_layers))
        self.pose_head = mlp(2 * width, width)
        self.pose_decoder = PoseDecoder(width, cfg.num_modes, pose_dims=self.pose_dims)

        self.latent_in = nn.Linear(dim + width, width)
        self.timestep = TimestepEmbedding(width)
        self.blocks = nn.ModuleList(DiTBlock(width, heads) for _ in range(cfg.denoiser_layers))
        self.final_norm = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))
        self.latent_out = nn.Linear(width, dim)
        for layer in (self.final_ada[1], self.latent_out):  # DiT: the output starts at zero
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    # ---- the causal context ---------------------------------------------------------------------
    def context(
        self, codes: list[torch.Tensor], rel_poses: torch.Tensor, commands: torch.Tensor, cache: RolloutCache | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Frames' codes -> (features (B, T, L, C) of every token, the condition (B, T, C) of the
        denoiser, poses (B, T, M, 2)), each at frame t describing frame t+1."""
        first = cache.position if cache is not None else 0
        (x,) = codes  # (B, T, D, h, w)
        B, T, _, h, _ = x.shape
        te_now, te_next = frame_rows(self.temporal_embeddings, first, T)  # (T, C) each
        pose = self.pose_encoder(rel_poses, commands)  # (B, T, C): the ego step to frame t+1, the command

        def embed(codes: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:  # (B, T, D, h, w) -> (B, T, C, h, w)
            tokens = self.code_in(rearrange(self.normalize(codes), "b t d h w -> b t (h w) d"))
            tokens = tokens + self.positions[:, None] + frame[None, :, None]
            if self.cfg.ego_conditioning:
                tokens = tokens + pose[:, :, None]
            return rearrange(tokens, "b t (h w) c -> b t c h w", h=h)

        # As OccWorld's: queries carry the embedding of the frame they describe (t + 1), keys that of their own.
        q, keys = embed(self.query_codes(x, rel_poses), te_next), embed(x, te_now)
        for temporal, spatial in zip(self.temporal, self.spatial):
            q = per_pixel([temporal], q, keys, cache=cache)
            q = rearrange(spatial(rearrange(q, "b t c h w -> (b t) (h w) c")), "(b t) (h w) c -> b t c h w", b=B, h=h)
        features = rearrange(q, "b t c h w -> b t (h w) c")
        summary = torch.cat([features.mean(2), pose], dim=-1)  # (B, T, 2C)
        poses = self.pose_decoder(self.pose_head(summary))
        return features, pose, poses

    # ---- the denoiser ---------------------------------------------------------------------------
    def denoise(
        self, x: torch.Tensor, timesteps: torch.Tensor, features: torch.Tensor, pose: torch.Tensor
    ) -> torch.Tensor:
        """The network's prediction for noisy normalized latents x (N, L, D) at `timesteps` (N,), given
        the context features (N, L, C) and pose tokens (N, C) of the frames before them."""
        tokens = self.latent_in(torch.cat([x, features], dim=-1))
        cond = self.timestep(timesteps) + pose
        for block in self.blocks:
            tokens = block(tokens, cond)
        shift, scale = self.final_ada(cond).chunk(2, dim=-1)
        return self.latent_out(modulate(self.final_norm(tokens), shift, scale))

    def denoising_loss(
        self, codes: list[torch.Tensor], targets: list[torch.Tensor], rel_poses: torch.Tensor, commands: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Teacher-forced training: frames' codes, the latents of the frames after them [(B, T, D, h, w)]
        -> (the denoiser's mean squared error at random noise levels (), poses (B, T, M, 2))."""
        self.check_inputs(codes, rel_poses, commands)
        (target,) = targets
        if self.training and not self.calibrated:
            self.calibrate(target)
        features, pose, poses = self.context(codes, rel_poses, commands, cache=None)
        x0 = rearrange(self.normalize(target), "b t d h w -> (b t) (h w) d")
        noisy, timesteps, wanted = self.schedule.training_pair(x0)
        predicted = self.denoise(noisy, timesteps, features.flatten(0, 1), pose.flatten(0, 1))
        return (predicted.float() - wanted.float()).square().mean(), poses

    @torch.no_grad()
    def calibrate(self, latents: torch.Tensor) -> None:
        """Set the latent normalization from a batch of latents (B, T, D, h, w)."""
        self.latent_shift.copy_(latents.float().mean(dim=(0, 1, 3, 4)))
        self.latent_scale.copy_(latents.float().std(dim=(0, 1, 3, 4)).clamp_min(1e-6))
        self.calibrated.fill_(True)

    def normalize(self, latents: torch.Tensor) -> torch.Tensor:
        """(B, T, D, h, w) in the tokenizer's units -> unit scale."""
        return (latents - self.latent_shift[:, None, None]) / self.latent_scale[:, None, None]

    # ---- the protocol -------------------------------------------------------------------------
    def forward(
        self,
        codes: list[torch.Tensor],
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        *,
        guide: Guide | None = None,  # single scale: nothing to guide
        cache: RolloutCache | None = None,
    ) -> ForecastOutput:
        """Draw every frame's next latent: ``latents`` [(B, T, D, h, w)], in the tokenizer's units."""
        features, pose, poses = self.context(codes, rel_poses, commands, cache)
        B, T, L, _ = features.shape
        (scale,) = self.scales
        shape = (B * T, L, scale.code_dim)
        noise = torch.zeros(shape, device=features.device, dtype=features.dtype)
        if self.cfg.sample_temperature > 0:
            noise = self.cfg.sample_temperature * torch.randn_like(noise)
        flat_features, flat_pose = features.flatten(0, 1), pose.flatten(0, 1)
        x = self.schedule.sample(
            lambda x, t: self.denoise(x, t, flat_features, flat_pose), noise, self.cfg.sampling_steps
        )
        x = rearrange(x, "(b t) (h w) d -> b t d h w", b=B, h=scale.grid[0])
        latents = x * self.latent_scale[:, None, None] + self.latent_shift[:, None, None]
        return ForecastOutput([], poses, [poses], latents=[latents])
