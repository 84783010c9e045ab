"""Options and steps that several commands share: the window, overwriting, inference on a device in a
precision, warnings said as ``warning:`` lines. Heavy modules are imported where they are used."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

from .._utils import printable

__all__ = [
    "FUTURE_COMMANDS",
    "add_crop",
    "add_future_commands",
    "add_inference",
    "add_overwrite",
    "add_window",
    "fitted",
    "inference_precision",
    "load_for_inference",
    "print_table",
    "report_warnings",
]

if TYPE_CHECKING:
    from torch import nn

T = TypeVar("T")

# OccWorld's protocol everywhere (docs/evaluation.md, "The command leak"): the recorded commands of the
# future frames, which a route planner gives a car; `hold` keeps the current one.
FUTURE_COMMANDS = ("ground_truth", "hold")


def add_overwrite(parser: argparse.ArgumentParser, what: str = "dataset") -> None:
    """--overwrite: replace what a command would write over (an index, or the output folder)."""
    replaced = "an index already there" if what == "index" else "OUT whole where it holds anything"
    parser.add_argument("--overwrite", action="store_true", help=f"replace {replaced} (default: refuse)")


def add_window(parser: argparse.ArgumentParser, what: str) -> None:
    """--history and --steps: the observed and forecast frames of a window (OccWorld: 5 and 6)."""
    parser.add_argument("--history", type=int, default=5, help=f"observed frames of {what} (default 5)")
    parser.add_argument("--steps", type=int, default=6, help=f"forecast frames of {what} (default 6: 3 s)")


def add_future_commands(parser: argparse.ArgumentParser) -> None:
    """--future-commands, one default for every command that forecasts."""
    parser.add_argument(
        "--future-commands",
        choices=FUTURE_COMMANDS,
        default=FUTURE_COMMANDS[0],
        help="the command of each future step: the recorded one (default, OccWorld's) or the current one held",
    )


def add_inference(parser: argparse.ArgumentParser) -> None:
    """--device, --precision and --exact-arithmetic of a command that runs a model."""
    from ..precision import PRECISIONS

    parser.add_argument("--device", help="cpu, cuda, cuda:1 ... (default: CUDA when available)")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help="autocast dtype (fp16: CUDA only)")
    parser.add_argument(
        "--exact-arithmetic",
        action="store_true",
        help="OccWorld's formulas, for bit-level parity with the official code (slower; docs/tokenizers.md)",
    )


def add_crop(parser: argparse.ArgumentParser, what: str) -> None:
    """--crop: fit `what` to the model's grid first."""
    parser.add_argument(
        "--crop", action="store_true", help=f"crop {what} to the model's grid first (as `occworlds data crop --like`)"
    )


def load_for_inference(args: argparse.Namespace) -> nn.Module:
    """--checkpoint on --device (default: CUDA when available), in eval mode."""
    import torch

    from ..models import from_pretrained

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    return from_pretrained(args.checkpoint).to(device).eval()


def inference_precision(args: argparse.Namespace, model: nn.Module | None) -> contextlib.ExitStack:
    """The --precision autocast and --exact-arithmetic of a command, as one context."""
    from ..precision import autocast, exact_arithmetic

    device = "cpu" if model is None else next(model.parameters()).device
    stack = contextlib.ExitStack()
    stack.enter_context(autocast(device, args.precision))
    stack.enter_context(exact_arithmetic(args.exact_arithmetic))
    return stack


def fitted(path: str, model: nn.Module) -> str:
    """--crop: `path` (a dataset or a scene of one) fitted to `model` in a temporary folder removed at exit,
    what the crop left out said on stderr."""
    from ..data.crop import describe_crop
    from ..data.fit import fitted_copy

    copy, index = report_warnings(lambda: fitted_copy(path, model.occupancy))
    for line in describe_crop(index.provenance["crop"]):
        print(f"--crop: {line}", file=sys.stderr)
    return str(copy)


def report_warnings(make: Callable[[], T]) -> T:
    """`make()`, its warnings printed as ``warning:`` lines (the library warns; the command line says it)."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = make()
    for warning in caught:
        print(f"warning: {printable(str(warning.message))}", file=sys.stderr)
    return result


def print_table(rows: list[tuple[str, ...]]) -> None:
    """Rows of cells in aligned columns, the first row the header."""
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip())
