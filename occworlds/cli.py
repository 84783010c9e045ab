"""The ``occworlds`` command line. Each subcommand is a thin shell over a library function."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from . import __version__
from .registry import KINDS, component_entry, list_components, plugin_failures

__all__ = ["main"]


def _summary(kind: str, name: str) -> str:
    doc = (component_entry(kind, name).obj.__doc__ or "").strip()
    return doc.splitlines()[0] if doc else ""


def _cmd_list(args: argparse.Namespace) -> int:
    pattern = args.pattern or "*"
    for kind in KINDS:
        names = list_components(kind, pattern)
        print(f"{kind}s ({len(names)}):")
        width = max((len(n) for n in names), default=0)
        for name in names:
            print(f"  {name:<{width}}  {_summary(kind, name)}".rstrip())
    for failure in plugin_failures().values():
        print(f"warning: {failure}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="occworlds", description="3D occupancy world models for autonomous driving.")
    parser.add_argument("--version", action="version", version=f"occworlds {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    listing = commands.add_parser("list", help="list registered components and model presets")
    listing.add_argument("pattern", nargs="?", help="shell-style filter, e.g. 'cascade*'")
    listing.set_defaults(func=_cmd_list)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
