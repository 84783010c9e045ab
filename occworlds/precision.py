"""Numeric precision by name, one rule for training, evaluation, forecasting and the benchmarks; and
OccWorld's exact arithmetic, for bit-level parity with the official code."""

from __future__ import annotations

import contextlib
import contextvars
import warnings
from collections.abc import Iterator
from typing import Literal, get_args

import torch

from .errors import InputError

__all__ = [
    "DTYPES",
    "PRECISIONS",
    "Precision",
    "autocast",
    "check_precision",
    "cpu_kind",
    "default_precisions",
    "exact_arithmetic",
    "is_exact_arithmetic",
    "native_bf16",
]

Precision = Literal["fp32", "bf16", "fp16"]
PRECISIONS: tuple[str, ...] = get_args(Precision)
DTYPES: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


def cpu_kind() -> str:
    """The CPU's vector instructions as torch dispatches them, in a few words: ``AMX``, ``AVX-512 BF16``,
    ``AVX-512`` or ``AVX2`` (``torch.backends.cpu.get_cpu_capability``)."""
    if _cpu_has("_is_amx_tile_supported"):
        return "AMX"
    if _cpu_has("_is_avx512_bf16_supported"):
        return "AVX-512 BF16"
    return torch.backends.cpu.get_cpu_capability().replace("AVX512", "AVX-512")


def _cpu_has(check: str) -> bool:
    return bool(getattr(torch.cpu, check, lambda: False)())


def native_bf16(device: torch.device | str) -> bool:
    """Whether `device` computes bf16 in hardware: a CUDA GPU that supports it, or a CPU with AVX-512 BF16
    or AMX. Elsewhere torch emulates bf16, many times slower than fp32 (``benchmarks/precision.py``)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return device.type == "cpu" and cpu_kind() in ("AMX", "AVX-512 BF16")


def default_precisions(device: torch.device | str) -> tuple[str, ...]:
    """The precisions worth running on `device`: fp32, and bf16 where it is native."""
    return ("fp32", "bf16") if native_bf16(device) else ("fp32",)


_warned: set[str] = set()  # device types already told that their bf16 is emulated


def check_precision(device: torch.device | str, precision: Precision) -> torch.device:
    """`device` if it can run `precision` (fp16 needs CUDA); bf16 where it is emulated is allowed after one
    warning per device type that says what it costs and what to do. Training checks before any step."""
    if precision not in PRECISIONS:
        raise InputError(f"Unknown precision {precision!r}; choose one of {', '.join(PRECISIONS)}.")
    device = torch.device(device)
    if precision == "fp16" and device.type != "cuda":
        raise InputError("precision fp16 needs CUDA; use bf16 on the CPU.")
    if precision == "bf16" and device.type not in _warned and not native_bf16(device):
        _warned.add(device.type)
        kind = cpu_kind() if device.type == "cpu" else "no bf16 support"
        warnings.warn(
            f"bf16 on this {device.type} ({kind}) is emulated: on an AVX2 EPYC a matmul ran 100 times and a 3 x 3 "
            "convolution 400 times slower than in fp32 (benchmarks/precision.py, docs/performance.md). Use "
            "precision fp32 here; bf16 pays on CPUs with AVX-512 BF16 or AMX and on GPUs.",
            RuntimeWarning,
            stacklevel=3,
        )
    return device


def autocast(device: torch.device | str, precision: Precision) -> contextlib.AbstractContextManager:
    """fp32: no autocast. bf16 / fp16: ``torch.autocast`` on `device`'s type (:func:`check_precision`). The
    quantizers' distances stay in float32 either way (see ``occworlds.quantizers``)."""
    device = check_precision(device, precision)
    if precision == "fp32":
        return contextlib.nullcontext()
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
