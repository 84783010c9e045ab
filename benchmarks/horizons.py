"""How the rollout's cost grows with the forecast horizon, with and without the cache.

    python benchmarks/horizons.py                          # 200 x 200 x 16, occworld and cascadeocc, 6 / 12 / 24 steps
    python benchmarks/horizons.py --tiny --horizons 2 4 8  # the -tiny presets: seconds
    python benchmarks/horizons.py --precision bf16 --device cuda --json out/horizons.json

With the cache each frame goes through the forecaster once, and step s only attends over the H + s
frames before it: the rollout's cost grows linearly with the horizon (the attention over the frames
seen grows too, a small share at these lengths). Without it, as OccWorld's code runs, every step
reruns the forecaster over all frames so far, so S steps cost about S (H + S / 2) frame passes:
quadratic. Per preset and horizon: FLOPs, median wall time and peak memory of both rollouts, and the
memory the cache keeps per frame. Random weights and history tokens (speed does not depend on
them); the forecaster's ``max_frames`` is raised to hold the longest horizon, which only lengthens
its table of temporal embeddings.
"""

from __future__ import annotations

import argparse
import json
from functools import partial
from pathlib import Path

import torch
from inference import HISTORY, gflops  # benchmarks/inference.py, beside this script

from occworlds.forecasters.base import RolloutCache
from occworlds.metrics import device_name, peak_memory_mb, time_call
from occworlds.models import WorldModel, build_model
from occworlds.precision import PRECISIONS, autocast
from occworlds.tokenizers.base import lookup_codes

PRESETS = ("occworld", "occworld-timemixer", "cascadeocc-plain", "cascadeocc")


class Rollouts:
    """One model and a random history; the rollouts of any horizon, cached or not."""

    def __init__(self, model: WorldModel, device: torch.device) -> None:
        self.model, self.device = model, device
        scales = model.forecaster.scales
        self.tokens = [torch.randint(s.codebook_size, (1, HISTORY, *s.grid), device=device) for s in scales]
        self.poses = torch.tensor([0.0, 2.0], device=device).expand(1, HISTORY, 2)  # 2 m forward per frame
        self.straight = torch.tensor([0.0, 0.0, 1.0], device=device)  # the command "go straight"

    def rollout(self, steps: int, use_cache: bool) -> object:
        commands = self.straight.expand(1, HISTORY + steps, 3)
        return self.model.rollout(
            self.tokens, self.poses, commands[:, :HISTORY], commands[:, HISTORY:], use_cache=use_cache
        )

    def cache_bytes_per_frame(self, frames: int) -> float:
        """What the cache holds after `frames` frames, per frame (fed at once: the same tensors)."""
        books, scales = self.model.tokenizer.codebooks(), self.model.forecaster.scales
        tokens = [torch.randint(s.codebook_size, (1, frames + 1, *s.grid), device=self.device) for s in scales]
        codes = [lookup_codes(t, book) for t, book in zip(tokens, books)]  # (1, F + 1, D, h, w)
        poses, commands = torch.zeros(1, frames, 2, device=self.device), self.straight.expand(1, frames, 3)
        cache = RolloutCache()
        self.model.predict([c[:, :-1] for c in codes], poses, commands, guide=lambda k, _: codes[k][:, 1:], cache=cache)
        return cache.nbytes / frames


def measure(name: str, args: argparse.Namespace, device: torch.device) -> list[dict]:
    torch.manual_seed(0)
    model = build_model(name, forecaster={"max_frames": HISTORY + max(args.horizons)}).to(device).eval()
    if not model.forecaster.supports_cache:
        raise SystemExit(f"{name}'s forecaster has no rollout cache: nothing to compare.")
    bench, rows = Rollouts(model, device), []
    with torch.no_grad(), autocast(device, args.precision):
        for steps in args.horizons:
            row: dict = {"preset": name, "steps": steps}
            for mode, use_cache in (("cached", True), ("uncached", False)):
                run = partial(bench.rollout, steps, use_cache)
                row[mode] = {"gflop": gflops(run)}  # also the warm-up call: an uncached 24 steps is minutes
                timing = time_call(run, device, repeats=args.repeats if use_cache else 1, warmup=0)
                row[mode] |= {"seconds": timing.median_ms / 1e3, "peak_mb": peak_memory_mb(run, device)}
            row["cache_mb_per_frame"] = bench.cache_bytes_per_frame(HISTORY + steps - 1) / 2**20
            rows.append(row)
    return rows


def print_table(report: dict) -> None:
    print(
        f"Rollout on {report['device']}, grid {report['grid']}, batch 1, {HISTORY} observed frames, "
        f"{report['precision']}, torch {report['torch']}\n"
    )
    print(
        "| preset | steps | GFLOP cached / uncached "
        "| s cached / uncached | peak MB cached / uncached | cache MB / frame |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for r in report["rows"]:
        c, u = r["cached"], r["uncached"]
        print(
            f"| {r['preset']} | {r['steps']} | {c['gflop']:,.1f} / {u['gflop']:,.1f} | {c['seconds']:.2f} / "
            f"{u['seconds']:.2f} | {c['peak_mb']:,.0f} / {u['peak_mb']:,.0f} | {r['cache_mb_per_frame']:.1f} |"
        )
    print("\nGrowth from the shortest horizon to each longer one (steps ratio; FLOPs ratio cached / uncached):")
    for preset in dict.fromkeys(r["preset"] for r in report["rows"]):
        rows = [r for r in report["rows"] if r["preset"] == preset]
        first = rows[0]
        growth = ", ".join(
            f"x{r['steps'] / first['steps']:.0f} steps: x{r['cached']['gflop'] / first['cached']['gflop']:.1f} / "
            f"x{r['uncached']['gflop'] / first['uncached']['gflop']:.1f}"
            for r in rows[1:]
        )
        print(f"- {preset}: {growth}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true", help="the -tiny presets on their 64 x 64 x 8 grid")
    parser.add_argument("--presets", nargs="+", default=["occworld", "cascadeocc"], choices=PRESETS)
    parser.add_argument("--horizons", nargs="+", type=int, default=[6, 12, 24], help="forecast steps")
    parser.add_argument("--precision", default="fp32", choices=PRECISIONS)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3, help="timed cached rollouts per row (uncached: one)")
    parser.add_argument("--json", help="also write the results to this file")
    args = parser.parse_args()
    args.horizons = sorted(set(args.horizons))
    device = torch.device(args.device)
    presets = [f"{p}-tiny" if args.tiny else p for p in args.presets]
    report: dict = {"device": device_name(device), "torch": torch.__version__, "precision": args.precision, "rows": []}
    for name in presets:
        report["rows"] += measure(name, args, device)
    report["grid"] = "x".join(map(str, build_model(presets[0]).tokenizer.grid_size))
    print_table(report)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
