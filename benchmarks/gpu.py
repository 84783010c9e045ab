"""The GPU suite: forecasting and training of the four full-size presets on one card.

    python benchmarks/gpu.py                                  # CUDA, full size (target: under 8 min on an H100)
    python benchmarks/gpu.py --device cpu --tiny --no-compile --presets cascadeocc \
        --precisions fp32 --train-precision fp32           # what CI runs

Per preset, on the card it names: forecast FPS and peak memory in fp32 and bf16, eager and with the
forecaster compiled by ``torch.compile`` (on a GPU in ``reduce-overhead`` mode, which replays the
static rollout's step as a CUDA graph; benchmarks/inference.py's measurement, with its count of
recompilations after warm-up); whether the cached rollout gives the full
recompute's tokens and trajectory on this device; and one world-model training step at the paper's
batch (OccWorld: 1 per GPU, 16-frame windows) in bf16, with and without activation checkpointing
(benchmarks/train.py's). Writes ``gpu.json`` and ``gpu.md`` (the tables docs/performance.md shows)
into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import inference  # benchmarks/inference.py and benchmarks/train.py, beside this script
import torch
import train

from occworlds.metrics import device_name
from occworlds.models import build_model
from occworlds.precision import PRECISIONS

PRESETS = ("occworld", "occworld-timemixer", "cascadeocc-plain", "cascadeocc")


def rollout_agreement(model: torch.nn.Module, window: dict[str, torch.Tensor]) -> dict[str, float]:
    """The cached rollout against the full recompute in fp32 on this device: equal tokens, trajectory gap."""
    with torch.no_grad():
        bench = inference.Forecasting(model, window)
        (cached, cached_poses, _), (full, full_poses, _) = bench.rollout(True), bench.rollout(False)
    return {
        "tokens_equal": min((a == b).float().mean().item() for a, b in zip(cached, full)),
        "max_pose_gap_m": (cached_poses - full_poses).abs().max().item(),
    }


def forecasting(names: list[str], device: torch.device, args: argparse.Namespace, tmp: Path) -> dict[str, dict]:
    results: dict[str, dict] = {}
    window = None
    for name in names:
        torch.manual_seed(0)
        model = build_model(name).to(device).eval()
        window = window or inference.scene_window(tuple(model.tokenizer.grid_size), tmp, device)
        results[name] = {"agreement": rollout_agreement(model, window), "rows": []}
        mode = "reduce-overhead" if device.type == "cuda" else "default"  # CUDA graphs where there are any
        for compiled in (None, mode) if args.compile else (None,):
            options = argparse.Namespace(precisions=args.precisions, repeats=args.repeats, compile=compiled)
            options.skip_uncached = True  # the agreement above runs it once; its time is inference.py's business
            rows = inference.measure(
                build_model(name).to(device).eval() if compiled else model, window, device, options
            )
            results[name]["rows"] += [row | {"compile": compiled} for row in rows]
    return results


def training(names: list[str], device: torch.device, args: argparse.Namespace, tmp: Path) -> list[dict]:
    grid = tuple(build_model(names[0]).tokenizer.grid_size)
    data = train.benchmark_data(tmp / "train", grid, ["world-model"])
    options = argparse.Namespace(steps=args.train_steps, device=str(device), precision=args.train_precision, fused=True)
    rows, tokenizers = [], {}
    for name in names:
        model = build_model(name)
        kind = model.config["tokenizer"]["type"]
        if kind not in tokenizers:
            tokenizers[kind] = train.save_random_tokenizer(model, tmp)
        for checkpointing in (False, True):
            rows.append(train.benchmark(name, "world-model", data, tokenizers[kind], checkpointing, options))
    return rows


def markdown(report: dict) -> str:
    lines = [
        f"GPU suite on **{report['device']}**, torch {report['torch']}, grid {report['grid']}, batch 1, "
        f"{report['seconds']:.0f} s in all (`python benchmarks/gpu.py`).",
        "",
        "| preset | precision | compile | forecast s | FPS | peak MB | recompiles after warm-up "
        "| cached = full rollout (tokens, pose gap m) |",
        "|---|---|---|---:|---:|---:|---:|---|",
    ]
    for name, result in report["forecasting"].items():
        agree = result["agreement"]
        same = f"{100 * agree['tokens_equal']:.1f}%, {agree['max_pose_gap_m']:.1e}"
        for r in result["rows"]:
            recompiles = "-" if r["graphs"] is None else r["graphs"]["after"]
            lines.append(
                f"| {name} | {r['precision']} | {r['compile'] or 'no'} | {r['seconds']['forecast']:.3f} | "
                f"{r['fps']:.1f} | {r['peak_mb']:,.0f} | {recompiles} | {same} |"
            )
    lines += [
        "",
        f"| preset | world-model step (16 frames, {report['train_precision']}, fused AdamW) | checkpointing "
        "| s/step | peak MB |",
        "|---|---|---|---:|---:|",
    ]
    for r in report["training"]:
        lines.append(
            f"| {r['preset']} | {r['trainable']:,} trainable | {'on' if r['checkpointing'] else 'off'} | "
            f"{r['seconds_per_step']:.2f} | {r['peak_mb']:,.0f} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--tiny", action="store_true", help="the -tiny presets on their 64 x 64 x 8 grid")
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    parser.add_argument("--no-compile", dest="compile", action="store_false", help="skip the torch.compile rows")
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=PRECISIONS)
    parser.add_argument(
        "--train-precision", default="bf16", choices=PRECISIONS, help="of the training rows (CPUs without bf16: fp32)"
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed forecasts per row, after a warm-up")
    parser.add_argument("--train-steps", type=int, default=3, help="timed training steps per row")
    parser.add_argument("--out", default="docs/benchmarks", help="folder for gpu.json and gpu.md")
    args = parser.parse_args()
    args.precisions = sorted(set(args.precisions), key=lambda p: p != "fp32")  # fp32 first: the reference
    device, start = torch.device(args.device), time.perf_counter()
    names = [f"{p}-tiny" if args.tiny else p for p in args.presets]
    report: dict = {"device": device_name(device), "torch": torch.__version__, "train_precision": args.train_precision}
    report["grid"] = "x".join(map(str, build_model(names[0]).tokenizer.grid_size))
    with tempfile.TemporaryDirectory(prefix="occworlds-gpu-") as tmp:
        report["forecasting"] = forecasting(names, device, args, Path(tmp))
        report["training"] = training(names, device, args, Path(tmp))
    report["seconds"] = time.perf_counter() - start
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "gpu.json").write_text(json.dumps(report, indent=2))
    (out / "gpu.md").write_text(markdown(report))
    print(markdown(report))


if __name__ == "__main__":
    main()
