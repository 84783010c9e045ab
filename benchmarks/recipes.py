"""How long the synthetic-v1 recipes take on this machine: the benchmark's generation, then each
training stage's seconds per step, times the steps of the recipe (and of the bundled model's).

    python benchmarks/recipes.py                                   # ~6 min on 2 CPU cores
    python benchmarks/recipes.py --json docs/benchmarks/recipes-epyc.json

The data is generated into a temporary folder and timed; each stage then trains ``--steps`` steps after
``--warmup`` (the engine's own ``elapsed_s`` per step, so set-up and the first steps' allocations are
left out) with the recipe as the README runs it, and its minutes are the recipe's steps at that rate.
Each stage's step is also counted in FLOPs (``torch.utils.flop_counter``, forward and backward of one
batch), and its rate set against the fp32 matmul peak of this machine on the same threads.
The world-model stage trains on the tokenizer of the short tokenizer run: a tokenizer costs the same
time trained or not. The bundled model's steps are its card's (``model_zoo/weights``); the docs quote
these figures through ``docs/tables.py``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch
from inference import gflops, matmul_peak_gflops  # benchmarks/inference.py, beside this script

from occworlds.data import get_benchmark
from occworlds.metrics import device_name
from occworlds.train import Trainer, load_recipe

ROOT = Path(__file__).resolve().parents[1]
RECIPES = {stage: ROOT / "recipes" / "synthetic-v1" / f"{stage}.yaml" for stage in ("tokenizer", "world-model")}
BUNDLE = "cascadeocc-tiny.synthetic"


def seconds_per_step(
    stage: str, data: Path, out: Path, args: argparse.Namespace, tokenizer: Path | None
) -> tuple[float, int, float]:
    """(seconds per step after the warm-up, the recipe's steps, GFLOP of a step) of one stage on `data`."""
    overrides = [
        f"data.root={data / 'train'}",
        f"data.cache={data / 'train' / '.cache'}",
        f"max_steps={args.warmup + args.steps}",
        "log_every=1",
        "checkpoint_every=100000",
        f"out={out}",
    ]
    config = load_recipe(RECIPES[stage], overrides)
    trainer = Trainer(config, tokenizer=tokenizer, device="cpu", progress=False)
    trainer.fit()
    elapsed = [json.loads(line)["elapsed_s"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    batch = next(iter(trainer.loader))
    flops = gflops(lambda: trainer._loss(batch)[0].backward())  # the optimizer's few FLOPs per weight aside
    recipe_steps = trainer.steps_per_epoch * config.epochs  # the whole recipe's, not the max_steps timed here
    return (elapsed[-1] - elapsed[args.warmup - 1]) / args.steps, recipe_steps, flops


def training_table(report: dict) -> str:
    """Each stage's counted FLOPs per step and the fraction of the fp32 matmul peak its steps reach."""
    peak = report["matmul_peak_gflops"]
    lines = [
        f"\n| stage | GFLOP / step (forward + backward) | s / step | GFLOP/s | % of the fp32 matmul peak ({peak:.0f}) "
        "|",
        "|---|---:|---:|---:|---:|",
    ]
    for stage in ("tokenizer", "world-model"):
        row = report[stage]
        rate = row["gflop_per_step"] / row["seconds_per_step"]
        lines.append(
            f"| {stage} | {row['gflop_per_step']:.1f} | {row['seconds_per_step']:.2f} | {rate:.1f} "
            f"| {100 * rate / peak:.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=30, help="timed steps per stage")
    parser.add_argument("--warmup", type=int, default=5, help="steps before the timing starts")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args()

    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="occworlds-recipes-") as tmp:
        data = Path(tmp) / "synthetic-v1"
        started = time.perf_counter()
        get_benchmark("synthetic-v1").generate(data, progress=False)
        rows["data"] = {"minutes": (time.perf_counter() - started) / 60}
        tokenizer_run = Path(tmp) / "tokenizer"
        for stage in ("tokenizer", "world-model"):
            tokenizer = tokenizer_run / "final" if stage == "world-model" else None
            rate, steps, flops = seconds_per_step(stage, data, Path(tmp) / stage, args, tokenizer)
            rows[stage] = {
                "seconds_per_step": rate, "recipe_steps": steps, "minutes": rate * steps / 60, "gflop_per_step": flops,
            }  # fmt: skip
    training = json.loads((ROOT / "model_zoo" / "weights" / BUNDLE / "card.json").read_text())["training"]
    rows["bundle"] = {
        "world_model_steps": training["steps"],
        "minutes": (rows["tokenizer"]["minutes"] + rows["world-model"]["seconds_per_step"] * training["steps"] / 60),
    }
    report = {
        "machine": device_name(torch.device("cpu")),
        "threads": torch.get_num_threads(),
        "matmul_peak_gflops": matmul_peak_gflops(torch.device("cpu"), "fp32"),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
        "command": "python benchmarks/recipes.py" + (f" --json {args.json}" if args.json else ""),
        **rows,
    }
    print("| what | steps | s / step | minutes |")
    print("|---|---:|---:|---:|")
    print(f"| generate synthetic-v1 | - | - | {rows['data']['minutes']:.1f} |")
    for stage in ("tokenizer", "world-model"):
        row = rows[stage]
        rate, steps, minutes = row["seconds_per_step"], row["recipe_steps"], row["minutes"]
        print(f"| train {stage} (recipe) | {steps} | {rate:.2f} | {minutes:.1f} |")
    bundle = rows["bundle"]
    what = f"the bundle (tokenizer + {bundle['world_model_steps']} world-model steps)"
    print(f"| {what} | - | - | {bundle['minutes']:.1f} |")
    print(f"\n{report['machine']}, {report['cpu_capability']}, torch {report['torch']}")
    print(training_table(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
