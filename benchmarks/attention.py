"""The attention kernel per shape: torch's fused SDPA against two batched matmuls, fp32 and bf16.

    python benchmarks/attention.py           # the shapes of the full-size presets: about a minute
    python benchmarks/attention.py --tiny    # a tenth of the sequences: seconds

``occworlds.layers.attention`` chooses between ``F.scaled_dot_product_attention`` and
``occworlds.layers.matmul_attention`` by device, precision and score-matrix size. This prints, for the
attention shapes of the full-size forecasters (per-pixel temporal attention at the first and second
U-Net level in the rollout's history pass and its one-frame steps and over a 16-frame training window,
the pose layers' attention over a frame's 50 x 50 scene queries, and a self-attention over 32 x 32 tokens
as the latent forecaster's), the median time of both
forward (no gradients) and forward + backward, and which one ``attention`` takes: the table that
decides the rule (docs/performance.md, "Fast paths tried").
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import NamedTuple

import torch
import torch.nn.functional as F

from occworlds.layers import causal_mask, matmul_attention, takes_matmuls
from occworlds.metrics import time_call
from occworlds.precision import DTYPES, default_precisions


class Shape(NamedTuple):
    name: str
    sequences: int  # N: pixels (per-pixel attention) or frames (the pose layers' scene attention)
    heads: int
    head_dim: int
    queries: int
    keys: int
    causal: bool


# OccWorld's forecaster, 50 x 50 tokens: 128 channels at level 0 and 512 at level 1's decoder, 8 heads.
SHAPES = [
    Shape("rollout, history pass, level 0", 2500, 8, 16, 5, 5, True),
    Shape("rollout, a step, level 0", 2500, 8, 16, 1, 10, True),
    Shape("rollout, a step, level 1 decoder", 625, 8, 64, 1, 10, True),
    Shape("training window, level 0", 2500, 8, 16, 15, 15, True),
    Shape("training window, level 1 decoder", 625, 8, 64, 15, 15, True),
    Shape("pose over the scene, training", 15, 8, 64, 1, 2500, False),
    Shape("self-attention over 32 x 32 tokens", 2, 8, 32, 1024, 1024, False),  # latent-dit-tiny's blocks
]
KERNELS: dict[str, Callable[..., torch.Tensor]] = {
    "fused": lambda q, k, v, mask: F.scaled_dot_product_attention(q, k, v, attn_mask=mask),
    "matmul": matmul_attention,
}


def sequences(shape: Shape, scale: float) -> int:
    """N scaled down by `scale`, at least one sequence."""
    return max(1, round(shape.sequences * scale))


def inputs(shape: Shape, dtype: torch.dtype, device: torch.device, scale: float) -> list[torch.Tensor]:
    """q, k, v (N, heads, T, d), N from :func:`sequences`."""
    n = sequences(shape, scale)
    sizes = (shape.queries, shape.keys, shape.keys)
    return [torch.randn(n, shape.heads, t, shape.head_dim, device=device, dtype=dtype) for t in sizes]


def time_ms(fn: Callable[[], object], device: torch.device, repeats: int) -> float:
    return time_call(fn, device, repeats=repeats).median_ms


def measure(
    shape: Shape, precision: str, device: torch.device, scale: float, repeats: int
) -> tuple[dict[str, float], bool]:
    """Forward and forward + backward milliseconds of each kernel on one shape; whether
    ``occworlds.layers.attention`` takes the matmuls there."""
    q, k, v = inputs(shape, DTYPES[precision], device, scale)
    mask = causal_mask(shape.queries, shape.keys, offset=shape.keys - shape.queries, device=device)
    mask = mask if shape.causal else None
    grads = [x.clone().requires_grad_() for x in (q, k, v)]
    row = {}
    for name, kernel in KERNELS.items():
        with torch.no_grad():
            row[f"{name} forward"] = time_ms(lambda kernel=kernel: kernel(q, k, v, mask), device, repeats)
        row[f"{name} fwd+bwd"] = time_ms(
            lambda kernel=kernel: kernel(*grads, mask).float().sum().backward(), device, repeats
        )
    return row, takes_matmuls(q, k)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true", help="a tenth of the sequences of each shape")
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--precisions", nargs="+", choices=["fp32", "bf16"], help="default: fp32, and bf16 where it is native"
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per kernel, after a warm-up call")
    args = parser.parse_args()
    device, scale = torch.device(args.device), 0.1 if args.tiny else 1.0
    args.precisions = args.precisions or list(default_precisions(device))
    torch.manual_seed(0)
    print(f"Attention on {device.type}, {torch.get_num_threads()} threads, torch {torch.__version__}; ms per call\n")
    print(
        "| shape | N x heads x d | queries / keys | precision | fused fwd | matmul fwd | fused fwd+bwd | "
        "matmul fwd+bwd | attention() takes |"
    )
    print("|---|---|---:|---|---:|---:|---:|---:|---|")
    for shape in SHAPES:
        for precision in args.precisions:
            r, matmuls = measure(shape, precision, device, scale, args.repeats)
            n = sequences(shape, scale)
            print(
                f"| {shape.name} | {n} x {shape.heads} x {shape.head_dim} | {shape.queries} / {shape.keys} | "
                f"{precision} | {r['fused forward']:.1f} | {r['matmul forward']:.1f} | {r['fused fwd+bwd']:.1f} | "
                f"{r['matmul fwd+bwd']:.1f} | {'matmul' if matmuls else 'fused'} |"
            )


if __name__ == "__main__":
    main()
