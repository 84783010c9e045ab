"""A command of the ``occworlds`` line: what it is for, how it is used, and the function that adds its
arguments, called only when the command runs (so ``occworlds --help`` imports nothing heavy)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass

__all__ = ["Command", "Handler", "add_command", "add_group"]

Handler = Callable[[argparse.Namespace], int]  # a command's work: the parsed arguments in, the exit status out


@dataclass(frozen=True)
class Command:
    """One (sub)command. `arguments` adds its options to its parser and returns its handler (which
    takes the parsed arguments and returns the exit status); a group adds its subcommands instead
    (:func:`add_group`) and returns None."""

    name: str
    help: str  # one line, in the list of its parent's --help
    description: str  # its own --help, above the options
    examples: Sequence[str]
    arguments: Callable[[argparse.ArgumentParser], Handler | None]


def add_command(commands: argparse._SubParsersAction, command: Command, *, full: bool = True) -> None:
    """Add `command` under `commands`; its options too when `full` (the command that runs, or every one)."""
    parser = commands.add_parser(
        command.name,
        help=command.help,
        description=command.description,
        epilog="examples:\n" + "\n".join(f"  {example}" for example in command.examples),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    if full:
        handler = command.arguments(parser)
        if handler is not None:
            parser.set_defaults(func=handler)


def add_group(parser: argparse.ArgumentParser, dest: str, commands: Sequence[Command]) -> None:
    """Subcommands under `parser` (``occworlds data synth``), every one with its options."""
    sub = parser.add_subparsers(dest=dest, metavar=dest.upper(), required=True)
    for command in commands:
        add_command(sub, command)
