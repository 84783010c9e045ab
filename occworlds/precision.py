"""Numeric precision by name, one rule for training, evaluation, forecasting and the benchmarks; and
OccWorld's exact arithmetic, for bit-level parity with the official code."""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator
from typing import Literal, get_args

import torch

from .errors import InputError

__all__ = ["DTYPES", "PRECISIONS", "Precision", "autocast", "exact_arithmetic", "is_exact_arithmetic"]

Precision = Literal["fp32", "bf16", "fp16"]
PRECISIONS: tuple[str, ...] = get_args(Precision)
DTYPES: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


def autocast(device: torch.device | str, precision: Precision) -> contextlib.AbstractContextManager:
    """fp32: no autocast. bf16 / fp16: ``torch.autocast`` on `device`'s type (fp16 needs CUDA). The
    quantizers' distances stay in float32 either way (see ``occworlds.quantizers``)."""
    if precision not in PRECISIONS:
        raise InputError(f"Unknown precision {precision!r}; choose one of {', '.join(PRECISIONS)}.")
    device = torch.device(device)
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision == "fp16" and device.type != "cuda":
        raise InputError("precision fp16 needs CUDA; use bf16 on the CPU.")
    return torch.autocast(device.type, dtype=DTYPES[precision])


_EXACT = contextvars.ContextVar("occworlds_exact_arithmetic", default=False)


@contextlib.contextmanager
def exact_arithmetic(enabled: bool = True) -> Iterator[None]:
    """Compute as OccWorld's code does, formula for formula, within this block.

    The default (fast) path computes the same functions with fused kernels, which round differently
    in the last bits: ``F.silu`` for OccWorld's ``x * sigmoid(x)``, ``scaled_dot_product_attention``
    for its ``bmm -> softmax -> bmm`` in the VQ-VAE's attention, and the codebook vectors of the observed
    frames in the rollout where OccWorld feeds the straight-through ``z + (e - z)``. Inside this block
    the official formulas run instead, so the official weights give the official outputs bit for bit
    on the same thread count (docs/tokenizers.md, "Parity"). Slower: use it to check parity.

    >>> with exact_arithmetic():  # doctest: +SKIP
    ...     forecast = model.forecast(occ, rel_poses, commands)
    """
    token = _EXACT.set(enabled)
    try:
        yield
    finally:
        _EXACT.reset(token)


def is_exact_arithmetic() -> bool:
    """Whether :func:`exact_arithmetic` is on here."""
    return _EXACT.get()
