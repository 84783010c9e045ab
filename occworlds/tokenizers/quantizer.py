"""Vector quantization with one codebook: OccWorld's quantizer, and the training aids it lacks.

The default is OccWorld's ``VectorQuantizer`` (taming-transformers ``VectorQuantizer2`` with
``legacy=True``): a learned ``nn.Embedding`` codebook initialised uniform(-1/V, 1/V), nearest code by
``||z||^2 + ||e||^2 - 2 z.e``, loss ``mean((sg[z_q] - z)^2) + beta * mean((z_q - sg[z])^2)`` and a
straight-through estimator. Options add what VQ-VAE-2 and later work rely on:

- ``ema``: codebook as exponential moving averages of assigned vectors (van den Oord et al. 2017,
  appendix; Razavi et al. 2019), with Laplace smoothing of cluster sizes; the loss is then the
  commitment term ``beta * mean((sg[z_q] - z)^2)`` only. Statistics are summed over processes
  under ``torch.distributed``.
- ``kmeans_init``: k-means on the first training batch seeds the codebook (Zeghidour et al. 2021).
- ``dead_code_threshold``: codes whose running usage falls below this many hits per step are
  restarted from random vectors of the current batch (Dhariwal et al. 2020).

Distances, assignments and updates always run in float32, also under autocast.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.distributed as dist
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from ..config import Config, ConfigError

__all__ = ["QuantizerConfig", "QuantizerOutput", "VectorQuantizer", "squared_distances"]


@dataclass(kw_only=True)
class QuantizerConfig(Config):
    """Options of :class:`VectorQuantizer`; the defaults are OccWorld's."""

    beta: float = 1.0  # commitment weight (OccWorld: 1.0)
    legacy: bool = True  # taming's legacy placement of beta (on the codebook term), as OccWorld
    ema: bool = False  # EMA codebook updates instead of the codebook loss
    decay: float = 0.99  # EMA decay of cluster sizes and sums
    eps: float = 1e-5  # Laplace smoothing of EMA cluster sizes
    kmeans_init: bool = False  # seed the codebook by k-means on the first training batch
    kmeans_iters: int = 10
    dead_code_threshold: float = 0.0  # restart codes used less than this per step on average; 0 = off
    usage_decay: float = 0.99  # running average of code usage (statistics and dead-code detection)

    def __post_init__(self) -> None:
        if not 0.0 < self.decay < 1.0 or not 0.0 < self.usage_decay < 1.0:
            raise ConfigError(f"decay and usage_decay must lie in (0, 1), got {self.decay} and {self.usage_decay}.")
        if self.beta < 0 or self.dead_code_threshold < 0:
            raise ConfigError("beta and dead_code_threshold must be >= 0.")


class QuantizerOutput(NamedTuple):
    quantized: torch.Tensor  # (N, D, *grid) codebook vectors, straight-through in training
    indices: torch.Tensor  # (N, *grid) int64
    loss: torch.Tensor  # () VQ loss
    stats: dict[str, torch.Tensor]  # perplexity, usage: fraction of codes used in the batch, dead codes


def squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, D), (V, D) -> (N, V) squared Euclidean distances, ||a||^2 + ||b||^2 - 2 a.b as OccWorld."""
    return a.pow(2).sum(1, keepdim=True) + b.pow(2).sum(1) - 2 * a @ b.t()


def _distributed() -> bool:
    return dist.is_available() and dist.is_initialized()


def _all_reduce(tensor: torch.Tensor) -> torch.Tensor:
    if _distributed():
        dist.all_reduce(tensor)
    return tensor


def _broadcast(tensor: torch.Tensor) -> torch.Tensor:
    if _distributed():
        dist.broadcast(tensor, src=0)
    return tensor


class VectorQuantizer(nn.Module):
    """Nearest-neighbour quantization of D-dimensional vectors against V codes.

    Takes channel-first maps ``(N, D, *grid)`` and returns a :class:`QuantizerOutput`. Buffers exist only
    for the options that need them, so the default state dict is exactly OccWorld's
    (``embedding.weight``).
    """

    def __init__(self, codebook_size: int, dim: int, config: QuantizerConfig | None = None) -> None:
        super().__init__()
        self.cfg = config or QuantizerConfig()
        self.codebook_size, self.dim = codebook_size, dim
        self.embedding = nn.Embedding(codebook_size, dim)
        self.embedding.weight.data.uniform_(-1.0 / codebook_size, 1.0 / codebook_size)
        persistent_usage = self.cfg.dead_code_threshold > 0  # restarts depend on it: resume needs it
        self.register_buffer("usage", torch.zeros(codebook_size), persistent=persistent_usage)
        if self.cfg.ema:
            self.embedding.weight.requires_grad_(False)
            self.register_buffer("cluster_size", torch.zeros(codebook_size))
            self.register_buffer("embed_avg", self.embedding.weight.detach().clone())
        if self.cfg.kmeans_init:
            self.register_buffer("initialized", torch.tensor(False))

    @property
    def codebook(self) -> torch.Tensor:
        """(V, D) the code vectors."""
        return self.embedding.weight

    def distances(self, flat: torch.Tensor) -> torch.Tensor:
        """(N, D) vectors -> (N, V) squared distances to every code, in float32."""
        return squared_distances(flat.float(), self.codebook.float())

    def indices_to_codes(self, indices: torch.Tensor) -> torch.Tensor:
        """(...) ids -> (..., D) code vectors."""
        return F.embedding(indices, self.codebook)

    def forward(self, z: torch.Tensor) -> QuantizerOutput:
        dtype = z.dtype
        with torch.autocast(device_type=z.device.type, enabled=False):
            z = z.float()
            flat = rearrange(z, "n d ... -> (n ...) d")
            if self.training and self.cfg.kmeans_init and not bool(self.initialized):
                self._kmeans_init(flat.detach())
            indices = self.distances(flat).argmin(1)
            z_q = self.indices_to_codes(indices).float()
            counts = torch.bincount(indices, minlength=self.codebook_size).float()
            if self.training:
                self._update(flat.detach(), indices, counts)
            if self.cfg.ema:
                loss = self.cfg.beta * F.mse_loss(z_q.detach(), flat)
            elif self.cfg.legacy:
                loss = F.mse_loss(z_q.detach(), flat) + self.cfg.beta * F.mse_loss(z_q, flat.detach())
            else:
                loss = self.cfg.beta * F.mse_loss(z_q.detach(), flat) + F.mse_loss(z_q, flat.detach())
            z_q = flat + (z_q - flat).detach()
            probs = counts / counts.sum().clamp_min(1)
            stats = {
                "perplexity": torch.exp(-(probs * probs.clamp_min(1e-12).log()).sum()),
                "usage": (counts > 0).float().mean(),
            }
            if self.cfg.dead_code_threshold > 0:
                stats["dead_codes"] = (self.usage < self.cfg.dead_code_threshold).float().sum()
        grid = z.shape[2:]
        quantized = rearrange(z_q, "(n g) d -> n d g", n=z.shape[0]).reshape(z.shape).to(dtype)
        return QuantizerOutput(quantized, indices.view(z.shape[0], *grid), loss, stats)

    # ---- training-only updates -------------------------------------------------------------
    @torch.no_grad()
    def _update(self, flat: torch.Tensor, indices: torch.Tensor, counts: torch.Tensor) -> None:
        counts = _all_reduce(counts.clone())
        self.usage.mul_(self.cfg.usage_decay).add_(counts, alpha=1 - self.cfg.usage_decay)
        if self.cfg.ema:
            sums = torch.zeros_like(self.embed_avg).index_add_(0, indices, flat)
            sums = _all_reduce(sums)
            self.cluster_size.mul_(self.cfg.decay).add_(counts, alpha=1 - self.cfg.decay)
            self.embed_avg.mul_(self.cfg.decay).add_(sums, alpha=1 - self.cfg.decay)
            n = self.cluster_size.sum()
            smoothed = (self.cluster_size + self.cfg.eps) / (n + self.codebook_size * self.cfg.eps) * n
            self.embedding.weight.copy_(self.embed_avg / smoothed[:, None])
        if self.cfg.dead_code_threshold > 0:
            self._restart_dead_codes(flat)

    @torch.no_grad()
    def _restart_dead_codes(self, flat: torch.Tensor) -> None:
        dead = self.usage < self.cfg.dead_code_threshold
        n_dead = int(dead.sum())
        if n_dead == 0:
            return
        picks = torch.randint(0, flat.shape[0], (n_dead,), device=flat.device)
        fresh = _broadcast(flat[picks].clone())  # every process restarts the same codes identically
        self.embedding.weight[dead] = fresh.to(self.embedding.weight.dtype)
        self.usage[dead] = self.cfg.dead_code_threshold  # it must now win vectors, or it is restarted again
        if self.cfg.ema:
            self.cluster_size[dead] = 1.0
            self.embed_avg[dead] = fresh

    @torch.no_grad()
    def _kmeans_init(self, flat: torch.Tensor) -> None:
        """Lloyd's k-means with k-means++ seeding (Arthur & Vassilvitskii 2007) on up to 64 V vectors."""
        samples = flat[torch.randperm(flat.shape[0], device=flat.device)[: self.codebook_size * 64]]
        centroids = samples[torch.randint(0, samples.shape[0], (1,), device=flat.device)]
        nearest = squared_distances(samples, centroids)[:, 0]
        for _ in range(1, self.codebook_size):  # each new seed drawn with probability ~ squared distance
            pick = torch.multinomial(nearest.clamp_min(0) + 1e-12, 1)
            centroids = torch.cat([centroids, samples[pick]])
            nearest = torch.minimum(nearest, squared_distances(samples, samples[pick])[:, 0])
        for _ in range(self.cfg.kmeans_iters):
            assign = squared_distances(samples, centroids).argmin(1)
            sums = torch.zeros_like(centroids).index_add_(0, assign, samples)
            counts = torch.bincount(assign, minlength=self.codebook_size).float()
            centroids = torch.where(counts[:, None] > 0, sums / counts.clamp_min(1)[:, None], centroids)
        centroids = _broadcast(centroids)
        self.embedding.weight.copy_(centroids)
        if self.cfg.ema:
            self.embed_avg.copy_(centroids)
            self.cluster_size.fill_(1.0)
        self.initialized.fill_(True)
