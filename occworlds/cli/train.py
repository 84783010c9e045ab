"""``occworlds train`` and ``occworlds recipes``: the two training stages, and the recipes shipped with
the package (docs/training.md)."""

from __future__ import annotations

import argparse
import signal
from pathlib import Path

from .command import Command, Handler, add_group
from .options import print_table

__all__ = ["COMMANDS"]

STAGE_2 = "occworlds train world-model --config synthetic-v1/world-model --tokenizer runs/tokenizer/final"


def _stage(stage: str) -> Command:
    def arguments(parser: argparse.ArgumentParser) -> Handler:
        parser.add_argument(
            "--config",
            required=True,
            help=f"a recipe file (YAML or JSON), or a shipped recipe's name (occworlds recipes list): "
            f"synthetic-v1/{stage}",
        )
        parser.add_argument(
            "--set", action="append", default=[], metavar="KEY=VALUE", help="override a field, e.g. optim.lr=5e-4"
        )
        parser.add_argument("--out", help="run folder (overrides the recipe's `out`)")
        parser.add_argument(
            "--max-steps", type=int, help="train N optimizer steps, the learning-rate schedule shortened to them"
        )
        parser.add_argument(
            "--resume", action="store_true", help="continue from the newest checkpoint in the run folder"
        )
        parser.add_argument(
            "--allow-recipe-change",
            action="store_true",
            help="resume even if the recipe now trains differently (the card records both values)",
        )
        parser.add_argument("--device", help="cpu, cuda, cuda:1 ... (default: CUDA when available)")
        if stage == "world-model":
            parser.add_argument("--tokenizer", required=True, help="the trained tokenizer: <tokenizer run>/final")
        return _train

    world = stage == "world-model"
    return Command(
        stage,
        "stage 2: forecasting (tokenizer frozen)" if world else "stage 1: reconstruction",
        (
            "Train the forecaster of a world model over a trained, frozen tokenizer: teacher-forced next-frame "
            "tokens and ego motion (OccWorld's stage 2)."
            if world
            else "Train a scene tokenizer to reconstruct occupancy through its codebooks (OccWorld's stage 1)."
        )
        + " Checkpoints are written atomically; Ctrl-C saves one and exits with status 130; --resume continues "
        "exactly where a run stopped. The exported model is <out>/final.",
        (
            (
                STAGE_2,
                "occworlds train world-model --config my.yaml --tokenizer tok/final --set model.type=occworld-tiny",
            )
            if world
            else (
                "occworlds train tokenizer --config synthetic-v1/tokenizer",
                "occworlds train tokenizer --config my.yaml --max-steps 30 --out runs/try",
            )
        ),
        arguments,
    )


def _train(args: argparse.Namespace) -> int:
    from ..train import Trainer, TrainingError, load_recipe

    overrides = list(args.set)
    if args.max_steps is not None:
        overrides += [f"max_steps={args.max_steps}", f"optim.schedule_steps={args.max_steps}"]
    config = load_recipe(args.config, overrides, out=args.out)
    if config.stage != args.stage:
        raise TrainingError(
            f"{args.config} is a {config.stage!r} recipe, not a {args.stage!r} one: "
            f"run `occworlds train {config.stage}`."
        )
    trainer = Trainer(
        config,
        tokenizer=getattr(args, "tokenizer", None),
        resume=args.resume,
        allow_recipe_change=args.allow_recipe_change,
        device=args.device,
    )
    if trainer.ctx.main and trainer.resumed_from is not None:
        print(f"resumed from step {trainer.step} of {trainer.total_steps} ({trainer.resumed_from})")
    summary = trainer.fit()
    if trainer.ctx.main:
        print(summary.table())
    if summary.stopped_early:  # saved; what follows in a shell line (`&& train world-model`) must not run
        return 128 + (trainer.stop_signal or signal.SIGINT)
    return 0


def _list(parser: argparse.ArgumentParser) -> Handler:
    def run(args: argparse.Namespace) -> int:
        from ..train import shipped_recipes

        rows = [("name", "stage", "what it trains")]
        rows += [(r.name, r.stage, r.summary) for r in shipped_recipes()]
        print_table(rows)
        return 0

    return run


def _copy(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("name", help="a recipe, or a group of them (occworlds recipes list): synthetic-v1")
    parser.add_argument("dest", nargs="?", default="recipes", help="the folder to copy into (default ./recipes)")

    def run(args: argparse.Namespace) -> int:
        from ..train import copy_recipes

        for path in copy_recipes(args.name, Path(args.dest)):
            print(f"wrote {path}")
        return 0

    return run


RECIPES = (
    Command(
        "list",
        "the recipes shipped with occworlds",
        "Every recipe that comes with the package, by the name --config takes.",
        ("occworlds recipes list",),
        _list,
    ),
    Command(
        "copy",
        "copy recipes here to edit them",
        "Copy a shipped recipe (or all of a group) into a folder, to read or change before training with it.",
        ("occworlds recipes copy synthetic-v1", "occworlds recipes copy cascadeocc/world-model my-recipes"),
        _copy,
    ),
)

COMMANDS = (
    Command(
        "train",
        "train a tokenizer, then a world model",
        "The two stages of OccWorld and CascadeOcc, from a recipe: first the tokenizer, then the world model "
        "over it (docs/training.md).",
        (
            "occworlds train tokenizer --config synthetic-v1/tokenizer",
            STAGE_2,
        ),
        lambda parser: add_group(parser, "stage", (_stage("tokenizer"), _stage("world-model"))),
    ),
    Command(
        "recipes",
        "the training recipes shipped with occworlds: list, copy",
        "The recipes of the docs' tables, installed with the package: --config takes their names.",
        ("occworlds recipes list", "occworlds recipes copy synthetic-v1"),
        lambda parser: add_group(parser, "recipes_command", RECIPES),
    ),
)
