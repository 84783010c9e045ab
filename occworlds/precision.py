"""Numeric precision by name, one rule for training, evaluation, forecasting and the benchmarks."""

from __future__ import annotations

import contextlib
from typing import Literal, get_args

import torch

__all__ = ["DTYPES", "PRECISIONS", "Precision", "autocast"]

Precision = Literal["fp32", "bf16", "fp16"]
PRECISIONS: tuple[str, ...] = get_args(Precision)
DTYPES: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


def autocast(device: torch.device | str, precision: Precision) -> contextlib.AbstractContextManager:
    """fp32: no autocast. bf16 / fp16: ``torch.autocast`` on `device`'s type (fp16 needs CUDA). The
    quantizers' distances stay in float32 either way (see ``occworlds.tokenizers.quantizer``)."""
    if precision not in PRECISIONS:
        raise ValueError(f"Unknown precision {precision!r}; choose one of {', '.join(PRECISIONS)}.")
    device = torch.device(device)
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision == "fp16" and device.type != "cuda":
        raise ValueError("precision fp16 needs CUDA; use bf16 on the CPU.")
    return torch.autocast(device.type, dtype=DTYPES[precision])
