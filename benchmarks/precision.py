"""What bf16 costs on this machine against fp32: a matmul and the decoder's kind of convolution, each
in both dtypes, and whether the CPU computes bf16 natively (AVX-512 BF16 or AMX).

    python benchmarks/precision.py

On a CPU without bf16 instructions (AVX2 only) torch emulates bf16 and both ops run many times slower
than fp32; `occworlds.precision` warns when bf16 is asked for there (docs/performance.md).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

from occworlds.precision import cpu_kind, native_bf16


def gflops(run: Callable[[], torch.Tensor], flop: float, repeats: int) -> float:
    run()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return flop / best / 1e9


def matmul(dtype: torch.dtype, n: int) -> Callable[[], torch.Tensor]:
    a = torch.randn(n, n, dtype=dtype)
    return lambda: a @ a


def conv(dtype: torch.dtype, channels: int, grid: int) -> Callable[[], torch.Tensor]:
    x, w = torch.randn(1, channels, grid, grid, dtype=dtype), torch.randn(channels, channels, 3, 3, dtype=dtype)
    return lambda: F.conv2d(x, w, padding=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=512, help="matmul size N of N x N x N (default 512)")
    parser.add_argument("--grid", type=int, default=64, help="convolution input H = W (default 64)")
    parser.add_argument("--channels", type=int, default=128, help="convolution channels in and out (default 128)")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs (default 3)")
    args = parser.parse_args()
    n, c, g = args.size, args.channels, args.grid
    threads = torch.get_num_threads()
    print(f"{cpu_kind()}, {threads} threads, torch {torch.__version__}; bf16 native: {native_bf16('cpu')}\n")
    print("| op | fp32 GFLOP/s | bf16 GFLOP/s | bf16 / fp32 |\n|---|---:|---:|---:|")
    rows = (
        (f"matmul {n}^3", lambda dtype: matmul(dtype, n), 2 * n**3),
        (f"conv 3x3, {c} -> {c} channels, {g} x {g}", lambda dtype: conv(dtype, c, g), 2 * c * c * 9 * g * g),
    )
    for name, make, flop in rows:
        fp32, bf16 = (gflops(make(dtype), flop, args.repeats) for dtype in (torch.float32, torch.bfloat16))
        print(f"| {name} | {fp32:.1f} | {bf16:.1f} | {bf16 / fp32:.2f} |")


if __name__ == "__main__":
    main()
