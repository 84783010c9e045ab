"""Scene tokenizers at full size: parameters, encode and decode time per frame, peak memory, token budget.

    python benchmarks/tokenizers.py            # 200 x 200 x 16, the configs of the presets
    python benchmarks/tokenizers.py --tiny     # a seconds-long smoke run
    python benchmarks/tokenizers.py --json out/tokenizers.json

Times are medians of --repeats calls on one frame (batch 1, T 1) under torch.no_grad(), after a
warm-up call; memory is the peak the call adds (RSS on CPU, the caching allocator on CUDA).
"""

from __future__ import annotations

import argparse
import json
import math

import torch

import occworlds
from occworlds.metrics import device_name, peak_memory_mb, time_call

TINY = dict(grid_size=(32, 32, 4), base_channels=16, z_channels=16, code_dim=16, codebook_size=64)


def measure(name: str, spec: dict, device: torch.device, repeats: int) -> dict:
    torch.manual_seed(0)
    model = occworlds.build("tokenizer", spec).to(device).eval()
    occ = torch.randint(0, model.num_classes, (1, 1, *model.grid_size), device=device)
    with torch.no_grad():
        tokens = model.encode(occ)
        encode = time_call(lambda: model.encode(occ), device, repeats=repeats)
        decode = time_call(lambda: model.decode(tokens), device, repeats=repeats)
        encode_mb = peak_memory_mb(lambda: model.encode(occ), device)
        decode_mb = peak_memory_mb(lambda: model.decode(tokens), device)
    scales = model.scales
    return {
        "tokenizer": name,
        "params": sum(p.numel() for p in model.parameters()),
        "encode_ms": encode.median_ms,
        "decode_ms": decode.median_ms,
        "encode_peak_mb": encode_mb,
        "decode_peak_mb": decode_mb,
        "token_grids": [list(s.grid) for s in scales],
        "tokens_per_frame": sum(s.grid[0] * s.grid[1] for s in scales),
        "bits_per_frame": sum(s.grid[0] * s.grid[1] * math.log2(s.codebook_size) for s in scales),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true", help="small grid and widths, for CI smoke runs")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args()
    device = torch.device(args.device)
    rows = []
    for name in ("vqvae", "vqvae2"):
        spec = {"type": name, **(TINY if args.tiny else {})}
        if args.tiny and name == "vqvae2":
            spec["level_channels"] = 16
        rows.append(measure(name, spec, device, args.repeats))
    grid = rows and ("tiny 32 x 32 x 4" if args.tiny else "200 x 200 x 16")
    print(f"Tokenizers on {device_name(device)}, grid {grid}, batch 1 frame, torch {torch.__version__}\n")
    header = ["tokenizer", "params", "encode ms/frame", "decode ms/frame", "peak MB (enc / dec)", "token grids"]
    print("| " + " | ".join([*header, "tokens/frame", "bits/frame"]) + " |")
    print("|---|---:|---:|---:|---:|---|---:|---:|")
    for r in rows:
        grids = ", ".join(f"{h}x{w}" for h, w in r["token_grids"])
        print(
            f"| {r['tokenizer']} | {r['params']:,} | {r['encode_ms']:.0f} | {r['decode_ms']:.0f} | "
            f"{r['encode_peak_mb']:.0f} / {r['decode_peak_mb']:.0f} | {grids} | {r['tokens_per_frame']:,} | "
            f"{r['bits_per_frame']:,.0f} |"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": device_name(device), "grid": grid, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
