"""The quantizer protocol: continuous code vectors in, the nearest of a finite set of codes out.

A tokenizer owns one quantizer per token scale and builds it from a spec in its config, giving it the
scale's structural fields: ``codebook_size`` (V) and ``dim`` (D, the code dimension)::

    q = quantizer(z)                # z (N, D, *grid) -> QuantizerOutput: quantized, indices, loss, stats
    codes = quantizer.embed(ids)    # (...) ids -> (..., D): what the decoder and forecasters see
    quantizer.codebook              # (V, D) every code vector

Implement :meth:`Quantizer.quantize_vectors` and :attr:`Quantizer.codebook`; the base runs it in float32
(also under autocast), reshapes, and computes the codebook statistics, in one place for every quantizer.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.distributed as dist
import torch.nn.functional as F
from einops import rearrange

from .._utils import check_allocation
from ..component import Component
from ..config import Config, ConfigError
from ..errors import InputError
from ..registry import register_base

__all__ = [
    "Quantizer",
    "QuantizerConfig",
    "QuantizerOutput",
    "all_reduce",
    "broadcast",
    "codebook_stats",
    "distributed",
    "squared_distances",
]


@dataclass(kw_only=True)
class QuantizerConfig(Config):
    """What every quantizer is given by its tokenizer (structural: never in a user's config)."""

    codebook_size: int  # V: the token ids of this scale, 0 .. V-1
    dim: int  # D: the code dimension

    def __post_init__(self) -> None:
        if self.codebook_size < 1 or self.dim < 1:
            raise ConfigError(f"codebook_size and dim must be >= 1, got {self.codebook_size} and {self.dim}.")
        try:  # a codebook and the statistics kept beside it, float32, several copies (EMA, restarts)
            check_allocation(self.codebook_size * self.dim, 4 * 4, f"A codebook of {self.codebook_size} x {self.dim}")
        except ValueError as error:
            raise ConfigError(str(error)) from None


class QuantizerOutput(NamedTuple):
    """What a quantizer gives back for a batch of vectors."""

    quantized: torch.Tensor  # (N, D, *grid) code vectors; gradients reach z as the quantizer defines
    indices: torch.Tensor  # (N, *grid) int64 in [0, V)
    loss: torch.Tensor  # () the quantizer's own loss (codebook, commitment, entropy, ...)
    stats: dict[str, torch.Tensor]  # perplexity, usage (fraction of codes used in the batch), and the quantizer's


def squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, D), (V, D) -> (N, V) squared Euclidean distances ``||a||^2 + ||b||^2 - 2 a.b``, the product
    accumulated in place by one ``addmm_`` (as VAR's ``quant.py``) instead of a third (N, V) temporary."""
    out = a.pow(2).sum(1, keepdim=True) + b.pow(2).sum(1)
    return out.addmm_(a, b.t(), alpha=-2)


def codebook_stats(indices: torch.Tensor, codebook_size: int) -> dict[str, torch.Tensor]:
    """Perplexity of the code histogram and the fraction of codes used, over the ids of one batch."""
    counts = torch.bincount(indices.flatten(), minlength=codebook_size).float()
    probs = counts / counts.sum().clamp_min(1)
    return {
        "perplexity": torch.exp(-(probs * probs.clamp_min(1e-12).log()).sum()),
        "usage": (counts > 0).float().mean(),
    }


def distributed() -> bool:
    """Whether this process is part of an initialised ``torch.distributed`` group."""

    return dist.is_available() and dist.is_initialized()


def all_reduce(tensor: torch.Tensor) -> torch.Tensor:
    """Summed over processes under ``torch.distributed``, unchanged otherwise (in place)."""
    if distributed():
        dist.all_reduce(tensor)
    return tensor


def broadcast(tensor: torch.Tensor) -> torch.Tensor:
    """Rank 0's value on every process under ``torch.distributed`` (in place)."""
    if distributed():
        dist.broadcast(tensor, src=0)
    return tensor


@register_base("quantizer")
class Quantizer(Component, abc.ABC):
    """Base class of quantizers. See the module docstring for the protocol."""

    Config = QuantizerConfig
    cfg: QuantizerConfig

    @property
    def codebook_size(self) -> int:
        return self.cfg.codebook_size

    @property
    @abc.abstractmethod
    def codebook(self) -> torch.Tensor:
        """(V, D) the code vectors: ``embed(i)`` is row i."""

    @abc.abstractmethod
    def quantize_vectors(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        """(M, D) float32 vectors -> (quantized (M, D), indices (M,) int64, loss (), extra stats)."""

    def embed(self, indices: torch.Tensor) -> torch.Tensor:
        """(...) ids -> (..., D) code vectors."""
        return F.embedding(indices, self.codebook)

    def forward(self, z: torch.Tensor) -> QuantizerOutput:
        """(N, D, *grid) channel-first vectors -> :class:`QuantizerOutput`, in z's dtype."""
        if z.dim() < 2 or z.shape[1] != self.cfg.dim:
            raise InputError(
                f"A quantizer of dim {self.cfg.dim} takes (N, {self.cfg.dim}, *grid), got {tuple(z.shape)}."
            )
        with torch.autocast(device_type=z.device.type, enabled=False):
            flat = rearrange(z.float(), "n d ... -> (n ...) d")
            quantized, indices, loss, extra = self.quantize_vectors(flat)
            stats = {**codebook_stats(indices, self.codebook_size), **extra}
        n, grid = z.shape[0], z.shape[2:]
        quantized = rearrange(quantized, "(n g) d -> n d g", n=n).reshape(z.shape).to(z.dtype)
        return QuantizerOutput(quantized, indices.view(n, *grid), loss, stats)
