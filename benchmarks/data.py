"""Data throughput: synthesis frames per second, and training windows per second from npz and from the cache.

python benchmarks/data.py             # 200 x 200 x 16 and 100 x 100 x 8, windows of 16 frames
python benchmarks/data.py --tiny      # seconds, for CI smoke runs
python benchmarks/data.py --json out/data.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from occworlds.data import OccupancyWindows, SynthConfig, collate_windows, synthesize
from occworlds.metrics import device_name


def windows_per_second(data: OccupancyWindows, workers: int, batches: int) -> float:
    loader = DataLoader(data, batch_size=1, num_workers=workers, collate_fn=collate_windows, shuffle=False)
    it = iter(loader)
    next(it)  # start-up (worker spawn, first cache map) is not throughput
    start = time.perf_counter()
    count = 0
    for _ in range(batches):
        try:
            next(it)
        except StopIteration:
            break
        count += 1
    return count / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true")
    parser.add_argument("--json")
    args = parser.parse_args()
    grids = [(48, 48, 8)] if args.tiny else [(200, 200, 16), (100, 100, 8)]
    scenes, frames, window, batches = (1, 12, 4, 5) if args.tiny else (3, 40, 16, 30)
    rows = []
    for grid in grids:
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            index = synthesize(tmp, scenes, config=SynthConfig(grid_size=grid, frames=frames), progress=False)
            synth_fps = scenes * frames / (time.perf_counter() - start)
            plain = OccupancyWindows(index, window, draws_per_scene=batches)
            cached = OccupancyWindows(index, window, draws_per_scene=batches, cache=Path(tmp) / "cache")
            for workers in (0, 2):
                rows.append(
                    {
                        "grid": "x".join(map(str, grid)),
                        "synth_frames_per_s": synth_fps,
                        "workers": workers,
                        "npz_windows_per_s": windows_per_second(plain, workers, batches),
                        "cache_windows_per_s": windows_per_second(cached, workers, batches),
                    }
                )
    print(f"Data on {device_name()}, windows of {window} frames, batch 1, torch {torch.__version__}\n")
    print("| grid | synthesis frames/s | DataLoader workers | npz windows/s | cache windows/s | speed-up |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        speedup = r["cache_windows_per_s"] / r["npz_windows_per_s"]
        print(
            f"| {r['grid']} | {r['synth_frames_per_s']:.1f} | {r['workers']} | {r['npz_windows_per_s']:.1f} | "
            f"{r['cache_windows_per_s']:.1f} | {speedup:.1f}x |"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"device": device_name(), "window": window, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
