"""Training throughput and peak memory of both stages, per preset, through the real engine.

    python benchmarks/train.py                         # 200 x 200 x 16, the four presets, CPU: ~15 min
    python benchmarks/train.py --tiny                  # the -tiny presets on 64 x 64 x 8: a minute
    python benchmarks/train.py --device cuda --precision bf16
    python benchmarks/train.py --presets cascadeocc --stages world-model --json out/train.json
    python benchmarks/train.py --checkpointing on --fused  # activation checkpointing only, fused AdamW

Each row runs :class:`occworlds.train.Trainer` on a synthetic scene with the recipe's window
(OccWorld: 10 frames for the tokenizer, 16 for the world model) and batch 1: one warm-up step, then
``--steps`` timed optimizer steps (samples/s from the engine's own log timestamps). Memory is the peak
the run adds to the process: resident set size on CPU, PyTorch's allocator on CUDA. Tokenizer rows
are per tokenizer (the presets share two); the world-model stage freezes a tokenizer whose weights are
random, which costs the same time as a trained one. Every row runs with and without activation
checkpointing (``--checkpointing``), the recipe's ``activation_checkpointing``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import torch

from occworlds import save_pretrained
from occworlds.data import SynthConfig, synthesize
from occworlds.metrics import device_name, peak_memory_mb
from occworlds.models import build_model
from occworlds.train import TrainConfig, Trainer

PRESETS = ("occworld", "occworld-timemixer", "cascadeocc-plain", "cascadeocc")
WINDOW = {"tokenizer": 10, "world-model": 16}


def benchmark(
    preset: str, stage: str, data: Path, tokenizer: Path | None, checkpointing: bool, args: argparse.Namespace
) -> dict:
    with tempfile.TemporaryDirectory(prefix="occworlds-bench-") as out:
        config = TrainConfig.from_dict(
            {
                "stage": stage,
                "model": preset,
                "data": {"root": str(data), "window": WINDOW[stage], "draws_per_scene": args.steps + 1},
                "optim": {"warmup_steps": 1, "fused": args.fused},
                "epochs": 1,
                "batch_size": 1,
                "precision": args.precision,
                "activation_checkpointing": checkpointing,
                "log_every": 1,
                "checkpoint_every": 10**9,
                "out": out,
            }
        )
        result: dict = {}

        def run() -> None:
            trainer = Trainer(config, tokenizer=tokenizer, device=args.device, progress=False)
            result["trainable"] = sum(p.numel() for p in trainer.module.parameters() if p.requires_grad)
            trainer.fit()

        result["peak_mb"] = peak_memory_mb(run, args.device)
        records = [json.loads(line) for line in (Path(out) / "metrics.jsonl").read_text().splitlines()]
    first, last = records[0], records[-1]  # the timed span starts after the warm-up step
    seconds = last["elapsed_s"] - first["elapsed_s"]
    result.update(
        preset=preset, stage=stage, checkpointing=checkpointing, samples_per_s=(last["step"] - first["step"]) / seconds
    )
    result["seconds_per_step"] = 1 / result["samples_per_s"]
    return result


def benchmark_data(folder: Path, grid: tuple[int, int, int], stages: list[str]) -> Path:
    """One synthetic scene long enough for the window of every stage in `stages`, and its next frame."""
    frames = max(WINDOW[s] for s in stages) + 2
    return synthesize(folder / "data", 1, config=SynthConfig(grid_size=grid, frames=frames), progress=False).root


def save_random_tokenizer(model: torch.nn.Module, folder: Path) -> Path:
    """`model`'s tokenizer with its random weights, for a world-model row to freeze: a trained one costs the same."""
    card = {"training": {"source": "benchmark: random weights (speed does not depend on them)"}}
    return save_pretrained(model.tokenizer, folder / model.config["tokenizer"]["type"], card=card)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true", help="the -tiny presets on their 64 x 64 x 8 grid")
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    parser.add_argument("--stages", nargs="+", default=["tokenizer", "world-model"], choices=list(WINDOW))
    parser.add_argument("--steps", type=int, default=3, help="timed optimizer steps per row")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "fp16"])
    parser.add_argument(
        "--checkpointing", nargs="+", default=["off", "on"], choices=["off", "on"], help="activation checkpointing"
    )
    parser.add_argument("--fused", action="store_true", help="torch's fused AdamW (optim.fused)")
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args()
    presets = [f"{p}-tiny" if args.tiny else p for p in args.presets]
    grid = tuple(build_model(presets[0]).tokenizer.grid_size)
    rows = []
    modes = [mode == "on" for mode in args.checkpointing]
    with tempfile.TemporaryDirectory() as tmp:
        data = benchmark_data(Path(tmp), grid, args.stages)
        tokenizers: dict[str, Path] = {}
        for preset in presets:
            model = build_model(preset)
            kind = model.config["tokenizer"]["type"]
            if kind not in tokenizers:
                tokenizers[kind] = save_random_tokenizer(model, Path(tmp))
                for checkpointing in modes if "tokenizer" in args.stages else ():
                    rows.append(benchmark(preset, "tokenizer", data, None, checkpointing, args) | {"preset": kind})
            for checkpointing in modes if "world-model" in args.stages else ():
                rows.append(benchmark(preset, "world-model", data, tokenizers[kind], checkpointing, args))
    print(
        f"Training on {device_name(args.device)}, grid {'x'.join(map(str, grid))}, batch 1, {args.precision}, "
        f"{'fused' if args.fused else 'for-loop'} AdamW, torch {torch.__version__}\n"
    )
    print("| stage | preset / tokenizer | window | checkpointing | trainable params | samples/s | s/step | peak MB |")
    print("|---|---|---:|---|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['stage']} | {r['preset']} | {WINDOW[r['stage']]} | {'on' if r['checkpointing'] else 'off'} | "
            f"{r['trainable']:,} | {r['samples_per_s']:.3f} | {r['seconds_per_step']:.1f} | {r['peak_mb']:,.0f} |"
        )
    if args.json:
        Path(args.json).write_text(
            json.dumps({"device": device_name(args.device), "grid": grid, "rows": rows}, indent=2)
        )


if __name__ == "__main__":
    main()
