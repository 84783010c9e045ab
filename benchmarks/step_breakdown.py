"""Where a world-model training step of the synthetic-v1 recipe spends its time, part by part.

    python benchmarks/step_breakdown.py                          # cascadeocc-tiny, 1 thread
    python benchmarks/step_breakdown.py --row occworld-tiny --threads 2
    python benchmarks/step_breakdown.py --set token_cache_gib=0     # every window quantized at every step

One row of the recipe (``recipes/synthetic-v1/world-model.yaml``), on a tokenizer of its family trained
one step (a tokenizer costs the same time trained or not) and two small synthetic scenes, through the
engine's own loss, backward and optimizer step: the tokenizer's parts (quantizing the window, the copy
prior's code affinities, the soft targets), the forecaster's forward, the token loss, then the
backward pass and the optimizer. Each part is timed where the step calls it, by wrapping that method
for the run; what the parts leave of the forward is the rest (the plan terms and losses, the checks).
Median of ``--steps`` steps after ``--warmup``.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path

import torch

from occworlds.data import SynthConfig, synthesize
from occworlds.models import build_model, world_model
from occworlds.train import Trainer, load_recipe

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "synthetic-v1" / "world-model.yaml"
TOKENIZER_RECIPE = ROOT / "recipes" / "synthetic-v1" / "tokenizer.yaml"


class Stopwatch:
    """Seconds spent in each wrapped callable during the current step."""

    def __init__(self) -> None:
        self.step: dict[str, float] = defaultdict(float)

    def wrap(self, label: str, fn: Callable) -> Callable:
        def timed(*args: object, **kwargs: object) -> object:
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.step[label] += time.perf_counter() - start

        return timed


def _epochs(trainer: Trainer) -> Iterator[dict]:
    """The trainer's batches, epoch after epoch (two scenes make an epoch of ten windows)."""
    for epoch in itertools.count():
        trainer.windows.set_epoch(epoch)
        trainer.sampler.set_epoch(epoch, 0)
        yield from trainer.loader


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--row", default="cascadeocc-tiny", help="the preset of the recipe's model.type")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the reproduction gives each run one)")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a recipe override")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="occworlds-breakdown-") as tmp:
        grid = tuple(build_model(args.row).tokenizer.grid_size)
        data = synthesize(Path(tmp) / "data", 2, config=SynthConfig(grid, frames=24), progress=False).root
        common = [f"model.type={args.row}", f"data.root={data}", "data.cache=null", "trackers=[]"]
        stage1 = [*common, "max_steps=1", "batch_size=1", f"out={Path(tmp) / 'tokenizer'}"]
        Trainer(load_recipe(TOKENIZER_RECIPE, stage1), device="cpu", progress=False).fit()
        stage2 = [
            *common,
            f"out={Path(tmp) / 'run'}",
            "checkpoint_every=100000",
            f"max_steps={args.warmup + args.steps + 1}",
            *args.set,
        ]
        trainer = Trainer(
            load_recipe(RECIPE, stage2), tokenizer=Path(tmp) / "tokenizer" / "final", device="cpu", progress=False
        )
        model, watch = trainer.module, Stopwatch()
        for label, name in (
            ("quantize the window", "quantize"),
            ("copy prior: code affinities", "code_affinities"),
            ("soft targets", "soft_labels"),
        ):
            setattr(model.tokenizer, name, watch.wrap(label, getattr(model.tokenizer, name)))
        model.forecaster.forward = watch.wrap("forecaster forward", model.forecaster.forward)
        world_model.token_cross_entropy = watch.wrap("token loss", world_model.token_cross_entropy)
        batches, steps = _epochs(trainer), []
        for _ in range(args.warmup + args.steps):
            watch.step = defaultdict(float)
            batch = next(batches)
            start = time.perf_counter()
            loss, _ = trainer._loss(batch)
            forward = time.perf_counter()
            trainer.optimization.backward(loss)
            backward = time.perf_counter()
            trainer._optimizer_step()
            end = time.perf_counter()
            parts = dict(watch.step)
            parts["rest of the forward"] = forward - start - sum(parts.values())
            steps.append(
                {**parts, "backward": backward - forward, "optimizer step": end - backward, "step": end - start}
            )
    timed = steps[args.warmup :]
    median = {k: statistics.median(s[k] for s in timed) for k in timed[0]}
    print(f"World-model step of {args.row} (recipe {RECIPE.relative_to(ROOT)}), {args.threads} thread(s), CPU")
    print("\n| part | ms | % of the step |\n|---|---:|---:|")
    for part, seconds in median.items():
        print(f"| {part} | {1e3 * seconds:.0f} | {100 * seconds / median['step']:.0f} |")


if __name__ == "__main__":
    main()
