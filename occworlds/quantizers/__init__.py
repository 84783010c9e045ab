"""Quantizers: the bottleneck of a tokenizer, one per token scale, chosen by a spec in its config.

Built in: ``vq`` (OccWorld's straight-through VQ, exact), ``ema-vq`` (EMA codebook, k-means seeding,
dead-code restarts) and ``lfq`` (MAGVIT-v2's lookup-free quantization). Plugins add more through
``@occworlds.register("quantizer", "ns:name")``; see docs/plugins.md.
"""

from .base import Quantizer, QuantizerConfig, QuantizerOutput, codebook_stats, squared_distances
from .lfq import LookupFreeQuantizer, LookupFreeQuantizerConfig
from .vq import EMAVectorQuantizer, EMAVectorQuantizerConfig, VectorQuantizer, VectorQuantizerConfig

__all__ = [
    "EMAVectorQuantizer",
    "EMAVectorQuantizerConfig",
    "LookupFreeQuantizer",
    "LookupFreeQuantizerConfig",
    "Quantizer",
    "QuantizerConfig",
    "QuantizerOutput",
    "VectorQuantizer",
    "VectorQuantizerConfig",
    "codebook_stats",
    "squared_distances",
]
