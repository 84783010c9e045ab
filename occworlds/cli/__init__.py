"""The ``occworlds`` command line, one room per group of commands, each a thin shell over the library:

=========== ============================================================
room        commands
=========== ============================================================
``zoo``     ``list``, ``zoo list | info | download``
``data``    ``data synth | benchmark | convert | check | crop | ...``
``train``   ``train tokenizer | world-model``, ``recipes list | copy``
``evaluate`` ``eval``
``plot``    ``plot``
``forecast`` ``forecast``, ``demo``, ``viz``, ``view``
``convert`` ``convert occworld``
=========== ============================================================

A room declares its commands (:class:`~.command.Command`) beside their handlers. Only the command that
runs adds its options, and handlers import what they use, so ``occworlds --help`` starts without torch.
Errors of the library (:class:`~occworlds.errors.OccworldsError`) and writes the file system refuses
print as one line and exit 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
from collections.abc import Collection, Sequence
from typing import TextIO

from .._utils import printable
from .._version import __version__
from ..errors import OccworldsError
from . import convert, data, evaluate, forecast, plot, train, zoo
from .command import add_command

__all__ = ["build_parser", "main"]

COMMANDS = (
    *zoo.COMMANDS,
    *data.COMMANDS,
    *train.COMMANDS,
    *evaluate.COMMANDS,
    *plot.COMMANDS,
    *forecast.COMMANDS,
    *convert.COMMANDS,
)
ERROR = 2  # argparse's status for a usage error, and ours for an error the user can fix


def build_parser(only: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The command-line parser; with `only`, the options of those commands alone (the others are listed)."""
    parser = argparse.ArgumentParser(
        prog="occworlds",
        description="3D occupancy world models for autonomous driving.",
        epilog="`occworlds COMMAND --help` describes a command, with examples.",
    )
    parser.add_argument("--version", action="version", version=f"occworlds {__version__}")
    parser.add_argument(
        "--traceback",
        "--debug",
        action="store_true",
        help="show the full traceback of an error (also with OCCWORLDS_DEBUG=1)",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMANDS:
        add_command(commands, command, full=only is None or command.name in only)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``occworlds`` command line with `argv` (default: ``sys.argv[1:]``); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    chosen = next((word for word in argv if not word.startswith("-")), None)
    parser = build_parser(only={chosen} if chosen else set())
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    stdout, sys.stdout = sys.stdout, _Printable(sys.stdout)  # names read from files print escaped
    try:
        return int(args.func(args) or 0)
    except Exception as error:
        message = _user_message(error)
        if message is None or args.traceback or os.environ.get("OCCWORLDS_DEBUG"):
            raise
        print(f"error: {printable(message)}", file=sys.stderr)
        return ERROR
    finally:
        sys.stdout = stdout


def _user_message(error: BaseException) -> str | None:
    """The one line for an error the user can fix: one of the library's, whose message says what to do, or
    a write the file system refused (full, read-only, forbidden); None for anything else, a bug."""
    from .._io import storage_advice

    advice = storage_advice(error) if isinstance(error, OSError) else None
    return advice or (str(error) if isinstance(error, OccworldsError) else None)


class _Printable(io.TextIOBase):
    """A text stream that writes into another with control characters escaped (:func:`printable`): a
    scene or folder named with terminal escapes shows its name, rather than clear the screen."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream

    def write(self, text: str) -> int:
        self.stream.write(printable(text))
        return len(text)

    def flush(self) -> None:
        self.stream.flush()

    def isatty(self) -> bool:
        return self.stream.isatty()
