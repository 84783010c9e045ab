"""Attention and feed-forward layers shared by the temporal mixers and the forecasters."""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn
from torch.utils.checkpoint import checkpoint

from .errors import InputError

__all__ = [
    "Attention",
    "Checkpointable",
    "FeedForward",
    "attention",
    "causal_mask",
    "matmul_attention",
    "set_activation_checkpointing",
    "takes_matmuls",
]

# Attention whose scores per sequence and head are at most this many takes explicit matmuls on the CPU in
# reduced precision (see attention()); larger score matrices are the fused kernel's, which never stores them.
SMALL_SCORES = 4096


def causal_mask(queries: int, keys: int, *, offset: int = 0, device: torch.device | None = None) -> torch.Tensor:
    """(queries, keys) bool, True where query i (at absolute position offset + i) may see key j <= offset + i."""
    q = torch.arange(queries, device=device)[:, None] + offset
    return torch.arange(keys, device=device)[None, :] <= q


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """softmax(q k^T / sqrt(d)) v for (N, heads, T, d) queries, keys and values; `mask` (Tq, Tk) bool,
    True = may attend.

    ``F.scaled_dot_product_attention`` computes it, except on the CPU in bf16 / fp16 where a sequence's
    scores are at most ``SMALL_SCORES`` (queries x keys), which take :func:`matmul_attention`: the
    forecasters' per-pixel temporal attention runs thousands of sequences of a few frames and their pose
    layers one query over a frame's scene, where torch's CPU kernel is slower in bf16 than in fp32 and
    two batched matmuls are up to 3.8x faster forward and 1.7-5.4x forward and backward (``benchmarks/attention.py``,
    docs/performance.md). fp32 and fp64 always take the kernel, so their results do not change.
    """
    if takes_matmuls(q, k):
        return matmul_attention(q, k, v, mask)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)


def takes_matmuls(q: torch.Tensor, k: torch.Tensor) -> bool:
    """Whether :func:`attention` computes these queries and keys with :func:`matmul_attention`."""
    small = q.shape[-2] * k.shape[-2] <= SMALL_SCORES
    return q.device.type == "cpu" and q.dtype in (torch.bfloat16, torch.float16) and small


def matmul_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """:func:`attention` as two batched matmuls, the softmax in float32 as the fused kernel's."""
    scores = (q * q.shape[-1] ** -0.5) @ k.transpose(-1, -2)  # (N, heads, Tq, Tk)
    if mask is not None:
        scores = scores.masked_fill(~mask, float("-inf"))
    return scores.softmax(-1, dtype=torch.float32).to(v.dtype) @ v


class Checkpointable(nn.Module):
    """A block whose activations may be recomputed in the backward pass instead of kept (activation
    checkpointing, ``torch.utils.checkpoint``): with ``checkpointing`` on and gradients recorded it keeps
    only its inputs. The forecasters' transformer layers and U-Net blocks and the tokenizers' stages are
    such blocks; :func:`set_activation_checkpointing` (the recipe's ``activation_checkpointing``) turns them on.
    """

    checkpointing: bool = False

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if self.checkpointing and torch.is_grad_enabled():
            # Non-reentrant: works with keyword arguments, inputs without gradients and torch.compile; the
            # RNG state is replayed, so dropout draws the same mask twice.
            return checkpoint(super().__call__, *args, use_reentrant=False, **kwargs)
        return super().__call__(*args, **kwargs)


def set_activation_checkpointing(module: nn.Module, enabled: bool = True) -> int:
    """Turn activation checkpointing on (or off) in every :class:`Checkpointable` block of `module`;
    return how many blocks there are. Gradients are unchanged; memory falls and a step costs about one
    more forward pass."""
    blocks = [m for m in module.modules() if isinstance(m, Checkpointable)]
    for block in blocks:
        block.checkpointing = enabled
    return len(blocks)


class Attention(nn.Module):
    """Multi-head attention of queries ``(N, Tq, dim)`` over a context ``(N, Tk, context_dim)``.

    Computes what ``nn.MultiheadAttention(dim, num_heads, kdim=context_dim, vdim=context_dim)`` does,
    with separate ``q_proj`` and ``kv_proj`` (so the context may be wider than the queries) and
    :func:`attention` as the kernel. ``project_context`` exposes the key/value
    projection so that callers can cache it during autoregressive rollout.
    """

    def __init__(self, dim: int, num_heads: int, context_dim: int | None = None) -> None:
        super().__init__()
        if dim % num_heads:
            raise InputError(f"Attention width {dim} is not divisible by num_heads {num_heads}.")
        self.num_heads = num_heads
        self.q_proj = nn.Linear(dim, dim)
        self.kv_proj = nn.Linear(context_dim or dim, 2 * dim)
        self.out_proj = nn.Linear(dim, dim)

    def project_context(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, Tk, C_ctx) -> keys and values, each (N, heads, Tk, head_dim)."""
        k, v = self.kv_proj(context).chunk(2, dim=-1)
        split = "n t (h d) -> n h t d"
        return rearrange(k, split, h=self.num_heads), rearrange(v, split, h=self.num_heads)

    def attend(
        self, x: torch.Tensor, keys: torch.Tensor, values: torch.Tensor, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Queries (N, Tq, dim) over projected keys/values; `mask` (Tq, Tk) bool, True = may attend."""
        q = rearrange(self.q_proj(x), "n t (h d) -> n h t d", h=self.num_heads)
        out = attention(q, keys, values, mask)
        return self.out_proj(rearrange(out, "n h t d -> n t (h d)"))

    def forward(self, x: torch.Tensor, context: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        keys, values = self.project_context(context)
        return self.attend(x, keys, values, mask)


class FeedForward(nn.Module):
    """Linear -> GELU -> Linear, OccWorld's ``FFN`` (``model/transformer/modules.py``)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))
