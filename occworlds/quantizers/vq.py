"""Nearest-neighbour vector quantization with one codebook: OccWorld's, and the EMA codebook of VQ-VAE-2.

``vq`` is OccWorld's ``VectorQuantizer`` (taming-transformers ``VectorQuantizer2`` with ``legacy=True``;
upstream ``model/VAE/quantizer.py``, commit 1ee7f77): a learned ``nn.Embedding`` codebook initialised
uniform(-1/V, 1/V), the nearest code by ``||z||^2 + ||e||^2 - 2 z.e``, the loss
``mean((sg[z_q] - z)^2) + beta * mean((z_q - sg[z])^2)`` and a straight-through estimator. Its default
state dict is exactly OccWorld's (``embedding.weight``).

``ema-vq`` learns the codebook as exponential moving averages of the vectors assigned to each code (van
den Oord et al. 2017, appendix; Razavi et al. 2019), with Laplace smoothing of cluster sizes; the loss is
then the commitment term ``beta * mean((sg[z_q] - z)^2)`` alone. Statistics are summed over processes
under ``torch.distributed``.

Both take the codebook hygiene that later work relies on, on by default for ``ema-vq``:

- ``kmeans_init``: k-means on the first training batch seeds the codebook (Zeghidour et al. 2021),
  sampled from the batches of every process.
- ``dead_code_threshold``: codes whose running usage falls below this many hits per step are
  restarted from random vectors of the current batch (Dhariwal et al. 2020).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn

from ..config import ConfigError
from ..registry import register
from .base import Quantizer, QuantizerConfig, all_reduce, broadcast, distributed, squared_distances

__all__ = ["EMAVectorQuantizer", "EMAVectorQuantizerConfig", "VectorQuantizer", "VectorQuantizerConfig"]


@dataclass(kw_only=True)
class CodebookHygiene(QuantizerConfig):
    """Options of every codebook quantizer here."""

    beta: float = 1.0  # commitment weight (OccWorld: 1.0)
    kmeans_init: bool = False  # seed the codebook by k-means on the first training batch
    kmeans_iters: int = 10
    dead_code_threshold: float = 0.0  # restart codes used less than this per step on average; 0 = off
    usage_decay: float = 0.99  # running average of code usage (dead-code detection)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.usage_decay < 1.0:
            raise ConfigError(f"usage_decay must lie in (0, 1), got {self.usage_decay}.")
        if self.beta < 0 or self.dead_code_threshold < 0:
            raise ConfigError("beta and dead_code_threshold must be >= 0.")


@dataclass(kw_only=True)
class VectorQuantizerConfig(CodebookHygiene):
    """``vq``; the defaults are OccWorld's."""

    legacy: bool = True  # taming's legacy placement of beta (on the codebook term), as OccWorld


@dataclass(kw_only=True)
class EMAVectorQuantizerConfig(CodebookHygiene):
    """``ema-vq``: EMA codebook, k-means seeding and dead-code restarts (the tiny presets' settings)."""

    decay: float = 0.99  # EMA decay of cluster sizes and sums
    eps: float = 1e-5  # Laplace smoothing of EMA cluster sizes
    kmeans_init: bool = True
    dead_code_threshold: float = 0.02

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.decay < 1.0:
            raise ConfigError(f"decay must lie in (0, 1), got {self.decay}.")


@register("quantizer", "vq")
class VectorQuantizer(Quantizer):
    """Nearest code of V learned D-dimensional codes, with a straight-through gradient.

    >>> vq = VectorQuantizer(codebook_size=512, dim=128)
    >>> vq(torch.randn(2, 128, 8, 8)).indices.shape
    torch.Size([2, 8, 8])
    """

    Config = VectorQuantizerConfig
    cfg: VectorQuantizerConfig

    def __init__(self, config: CodebookHygiene | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        V, D = self.cfg.codebook_size, self.cfg.dim
        self.embedding = nn.Embedding(V, D)
        self.embedding.weight.data.uniform_(-1.0 / V, 1.0 / V)
        # Buffers exist only for the options that need them, so the default state dict is OccWorld's.
        persistent_usage = self.cfg.dead_code_threshold > 0  # restarts depend on it: resume needs it
        self.register_buffer("usage", torch.zeros(V), persistent=persistent_usage)
        if self.cfg.kmeans_init:
            self.register_buffer("initialized", torch.tensor(False))

    @property
    def codebook(self) -> torch.Tensor:
        return self.embedding.weight

    def quantize_vectors(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        if self.training and self.cfg.kmeans_init and not bool(self.initialized):
            self._kmeans_init(flat.detach())
        indices = squared_distances(flat, self.codebook.float()).argmin(1)
        z_q = self.embed(indices).float()
        if self.training:
            self._update(flat.detach(), indices)
        loss = self.codebook_loss(flat, z_q)
        stats = {}
        if self.cfg.dead_code_threshold > 0:
            stats["dead_codes"] = (self.usage < self.cfg.dead_code_threshold).float().sum()
        return flat + (z_q - flat).detach(), indices, loss, stats

    def codebook_loss(self, z: torch.Tensor, z_q: torch.Tensor) -> torch.Tensor:
        """The codebook and commitment terms, with beta where taming puts it."""
        to_codes, to_inputs = F.mse_loss(z_q, z.detach()), F.mse_loss(z_q.detach(), z)
        if self.cfg.legacy:
            return to_inputs + self.cfg.beta * to_codes
        return self.cfg.beta * to_inputs + to_codes

    # ---- training-only updates -------------------------------------------------------------
    @torch.no_grad()
    def _update(self, flat: torch.Tensor, indices: torch.Tensor) -> None:
        counts = all_reduce(torch.bincount(indices, minlength=self.codebook_size).float())
        self.usage.mul_(self.cfg.usage_decay).add_(counts, alpha=1 - self.cfg.usage_decay)
        self.update_codebook(flat, indices, counts)
        if self.cfg.dead_code_threshold > 0:
            self._restart_dead_codes(flat)

    def update_codebook(self, flat: torch.Tensor, indices: torch.Tensor, counts: torch.Tensor) -> None:
        """A step's codebook update besides the gradient's: none for a learned codebook."""

    def set_codes(self, which: torch.Tensor | slice, vectors: torch.Tensor) -> None:
        """Overwrite some codes (restarts, k-means), with whatever state tracks them."""
        self.embedding.weight[which] = vectors.to(self.embedding.weight.dtype)

    @torch.no_grad()
    def _restart_dead_codes(self, flat: torch.Tensor) -> None:
        dead = self.usage < self.cfg.dead_code_threshold
        n_dead = int(dead.sum())
        if n_dead == 0:
            return
        picks = torch.randint(0, flat.shape[0], (n_dead,), device=flat.device)
        self.set_codes(dead, broadcast(flat[picks].clone()))  # every process restarts the same codes identically
        self.usage[dead] = self.cfg.dead_code_threshold  # it must now win vectors, or it is restarted again

    @torch.no_grad()
    def _kmeans_init(self, flat: torch.Tensor) -> None:
        """Lloyd's k-means with k-means++ seeding (Arthur & Vassilvitskii 2007) on up to 64 V vectors,
        drawn evenly from the batches of every process; rank 0's result is every process's."""
        V = self.codebook_size
        samples = _sample_across_processes(flat, V * 64)
        centroids = samples[torch.randint(0, samples.shape[0], (1,), device=flat.device)]
        nearest = squared_distances(samples, centroids)[:, 0]
        for _ in range(1, V):  # each new seed drawn with probability ~ squared distance
            pick = torch.multinomial(nearest.clamp_min(0) + 1e-12, 1)
            centroids = torch.cat([centroids, samples[pick]])
            nearest = torch.minimum(nearest, squared_distances(samples, samples[pick])[:, 0])
        for _ in range(self.cfg.kmeans_iters):
            assign = squared_distances(samples, centroids).argmin(1)
            sums = torch.zeros_like(centroids).index_add_(0, assign, samples)
            counts = torch.bincount(assign, minlength=V).float()
            centroids = torch.where(counts[:, None] > 0, sums / counts.clamp_min(1)[:, None], centroids)
        self.set_codes(slice(None), broadcast(centroids))
        self.initialized.fill_(True)


@register("quantizer", "ema-vq")
class EMAVectorQuantizer(VectorQuantizer):
    """:class:`VectorQuantizer` whose codebook follows EMAs of its assigned vectors, not the gradient."""

    Config = EMAVectorQuantizerConfig
    cfg: EMAVectorQuantizerConfig

    def __init__(self, config: EMAVectorQuantizerConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        self.embedding.weight.requires_grad_(False)
        self.register_buffer("cluster_size", torch.zeros(self.codebook_size))
        self.register_buffer("embed_avg", self.embedding.weight.detach().clone())

    def codebook_loss(self, z: torch.Tensor, z_q: torch.Tensor) -> torch.Tensor:
        return self.cfg.beta * F.mse_loss(z_q.detach(), z)  # commitment only: the EMA moves the codes

    def update_codebook(self, flat: torch.Tensor, indices: torch.Tensor, counts: torch.Tensor) -> None:
        sums = all_reduce(torch.zeros_like(self.embed_avg).index_add_(0, indices, flat))
        self.cluster_size.mul_(self.cfg.decay).add_(counts, alpha=1 - self.cfg.decay)
        self.embed_avg.mul_(self.cfg.decay).add_(sums, alpha=1 - self.cfg.decay)
        n = self.cluster_size.sum()
        smoothed = (self.cluster_size + self.cfg.eps) / (n + self.codebook_size * self.cfg.eps) * n
        self.embedding.weight.copy_(self.embed_avg / smoothed[:, None])

    def set_codes(self, which: torch.Tensor | slice, vectors: torch.Tensor) -> None:
        super().set_codes(which, vectors)
        self.cluster_size[which] = 1.0
        self.embed_avg[which] = vectors


def _sample_across_processes(flat: torch.Tensor, n: int) -> torch.Tensor:
    """Up to `n` random rows of `flat`, an equal share from every process (all gathered) under DDP."""
    world = dist.get_world_size() if distributed() else 1
    share = -(-n // world)
    picks = torch.randperm(flat.shape[0], device=flat.device)[:share]
    if world == 1:
        return flat[picks]
    if flat.shape[0] < share:  # every process must send as many: draw with replacement
        picks = torch.randint(0, flat.shape[0], (share,), device=flat.device)
    gathered = [torch.empty_like(flat[picks]) for _ in range(world)]
    dist.all_gather(gathered, flat[picks].contiguous())
    return torch.cat(gathered)
