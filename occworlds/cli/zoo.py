"""``occworlds list`` and ``occworlds zoo``: what is registered, and the pretrained models."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping

from .command import Command, Handler, add_group
from .options import print_table

__all__ = ["COMMANDS"]


def _list(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("pattern", nargs="?", default="*", help="shell-style filter, e.g. 'cascade*'")

    def run(args: argparse.Namespace) -> int:
        from .. import models  # noqa: F401  every built-in family, registered
        from ..registry import KINDS, component_entry, list_components, plugin_failures

        for kind in KINDS:
            names = list_components(kind, args.pattern)
            print(f"{kind}s ({len(names)}):")
            entries = [component_entry(kind, name) for name in names]
            rows = [(f"  {e.name}", e.provider, _summary(e.obj)) for e in entries]
            if rows:
                print_table(rows)
        for failure in plugin_failures().values():
            print(f"warning: {failure}", file=sys.stderr)
        return 0

    return run


def _summary(obj: object) -> str:
    doc = (obj.__doc__ or "").strip()
    return doc.splitlines()[0] if doc else ""


def _zoo_list(parser: argparse.ArgumentParser) -> Handler:
    def run(args: argparse.Namespace) -> int:
        from ..hub import default_zoo

        zoo = default_zoo()
        rows = [("name", "kind", "architecture", "grid", "weights")]
        rows += [(e.name, e.kind, e.preset or "custom", e.grid, e.where) for e in map(zoo.entry, zoo.names())]
        print_table(rows)
        return 0

    return run


def _zoo_info(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("name", help="a zoo name (occworlds zoo list)")
    parser.add_argument("--json", action="store_true", help="the catalogue's entry as it is, in JSON")

    def run(args: argparse.Namespace) -> int:
        import json

        from ..hub import default_zoo

        entry = default_zoo().entry(args.name)
        if args.json:
            print(json.dumps(entry.to_dict(), indent=2))
            return 0
        rows = [
            ("name", entry.name),
            ("kind", entry.kind),
            ("architecture", entry.preset or "custom"),
            ("grid", entry.grid),
            ("weights", entry.where),
            ("size", "-" if entry.size_bytes is None else f"{entry.size_bytes / 1e6:.1f} MB"),
            ("sha256", entry.sha256 or "-"),
            ("licence", entry.license),
            ("training data", entry.training_data),
            ("recipes", ", ".join(entry.recipe) or "-"),
        ]
        rows += [(f"metric {key}", value) for key, value in _figures(entry.metrics)]
        if entry.metrics_command:
            rows.append(("measured by", entry.metrics_command))
        print(entry.description)
        print()
        print_table(rows)
        return 0

    return run


def _figures(metrics: Mapping[str, object], prefix: str = "") -> list[tuple[str, str]]:
    """(name, figures) rows of a metrics tree: nested names joined, number lists as ``a / b / c``."""
    rows = []
    for key, value in metrics.items():
        if isinstance(value, Mapping):
            rows += _figures(value, f"{prefix}{key} ")
        elif isinstance(value, (list, tuple)):
            rows.append((f"{prefix}{key}", " / ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in value)))
        else:
            rows.append((f"{prefix}{key}", f"{value:.2f}" if isinstance(value, float) else str(value)))
    return rows


def _zoo_download(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("name", help="a zoo name (occworlds zoo list)")
    parser.add_argument("--cache-dir", help="the cache folder (default: HF_HUB_CACHE)")
    parser.add_argument("--force", action="store_true", help="download again even if cached")

    def run(args: argparse.Namespace) -> int:
        from ..hub import resolve

        path = resolve(args.name, cache_dir=args.cache_dir, force_download=args.force)  # weights and config.json
        print(f"{args.name}: {path} (sha256 verified)")
        return 0

    return run


ZOO = (
    Command(
        "list",
        "every entry, the grid it expects and where its weights are",
        "The catalogue's entries: bundled in the package, pinned on the Hugging Face Hub, or published elsewhere.",
        ("occworlds zoo list",),
        _zoo_list,
    ),
    Command(
        "info",
        "all the catalogue says of one entry: source, sha256, occupancy, metrics",
        "One entry as a table (--json: the catalogue's entry as data).",
        ("occworlds zoo info cascadeocc-tiny.synthetic", "occworlds zoo info cascadeocc-tiny.synthetic --json"),
        _zoo_info,
    ),
    Command(
        "download",
        "fetch (pinned, sha256-checked) into the Hugging Face cache",
        "Download a hub entry at its pinned commit and check its sha256, to load it offline later.",
        ("occworlds zoo download NAME", "HF_HUB_CACHE=/shared/hf occworlds zoo download NAME"),
        _zoo_download,
    ),
)

COMMANDS = (
    Command(
        "list",
        "list registered components and model presets, with the package that provides each",
        "Every quantizer, tokenizer, mixer, forecaster and model preset the registries hold, built in or from "
        "plugins, and plugins that failed to load.",
        ("occworlds list", "occworlds list 'cascade*'"),
        _list,
    ),
    Command(
        "zoo",
        "the catalogue of pretrained models",
        "Named, pinned and hashed checkpoints (architecture.tag, as timm): build_model(name) loads one.",
        ("occworlds zoo list", "occworlds zoo info cascadeocc-tiny.synthetic"),
        lambda parser: add_group(parser, "zoo_command", ZOO),
    ),
)
