"""``occworlds convert``: other codebases' checkpoints as occworlds folders."""

from __future__ import annotations

import argparse

from .command import Command, Handler, add_group

__all__ = ["COMMANDS"]


def _occworld(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("checkpoint", help="the .pth file (read with torch.load(weights_only=True) only)")
    parser.add_argument("out", help="the folder to write")

    def run(args: argparse.Namespace) -> int:
        from ..convert import import_occworld

        out = import_occworld(args.checkpoint, args.out)
        print(f"wrote {out}: load it with occworlds.from_pretrained({str(out)!r})")
        return 0

    return run


SOURCES = (
    Command(
        "occworld",
        "OccWorld's latest.pth (world model or VAE) -> an occworlds folder",
        "Import the official OccWorld release: its world model or its VAE, checked against the reference's "
        "state_dict names (docs/model-zoo.md).",
        ("occworlds convert occworld out/occworld/latest.pth occworld-official",),
        _occworld,
    ),
)

COMMANDS = (
    Command(
        "convert",
        "import another codebase's checkpoint",
        "Checkpoints of other codebases, as occworlds folders that from_pretrained loads.",
        ("occworlds convert occworld latest.pth occworld-official",),
        lambda parser: add_group(parser, "source", SOURCES),
    ),
)
