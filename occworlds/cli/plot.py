"""``occworlds plot``: training curves of runs, or an evaluation's figures against the horizon."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..errors import InputError
from .command import Command, Handler

__all__ = ["COMMANDS"]


def _plot(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument(
        "paths", nargs="+", metavar="PATH", help="run folders (their metrics.jsonl), or one `eval --json` report"
    )
    parser.add_argument("--out", help="the figure: .png, .svg or .pdf (default: curves.png, or REPORT-horizons.png)")
    parser.add_argument("--dpi", type=float, default=150, help="pixels per inch of a PNG (default 150)")

    def run(args: argparse.Namespace) -> int:
        from ..train.logs import read_log
        from ..viz.curves import horizon_figure, training_figure
        from ..viz.figures import save_figure

        paths = [Path(p) for p in args.paths]
        reports = [p for p in paths if p.suffix == ".json"]
        if reports:
            if len(paths) != 1:
                raise InputError("plot draws one evaluation report (its rows overlaid), or run folders; not both.")
            figure = horizon_figure(json.loads(reports[0].read_text()))
            out = args.out or reports[0].with_name(f"{reports[0].stem}-horizons.png")
        else:
            missing = [str(p) for p in paths if not (p / "metrics.jsonl").is_file()]
            if missing:
                raise InputError(f"No metrics.jsonl in {missing}: give run folders that `occworlds train` wrote.")
            names = [p.resolve().name for p in paths]
            names = names if len(set(names)) == len(names) else [str(p) for p in paths]  # tell twins apart
            figure = training_figure({name: read_log(p) for name, p in zip(names, paths)})
            out = args.out or "curves.png"
        print(f"wrote {save_figure(figure, out, dpi=args.dpi)}")
        return 0

    return run


COMMANDS = (
    Command(
        "plot",
        "training curves of runs, or an evaluation against the horizon",
        "Draw the training loss, learning rate and validation metrics of one or more runs against the step "
        "(runs overlaid), or the mIoU, IoU, L2 and collisions of an `occworlds eval --json` report against the "
        "horizon for its row and its references, with the 95 % intervals.",
        ("occworlds plot runs/tok runs/tok-lr2 --out curves.pdf", "occworlds plot report.json"),
        _plot,
    ),
)
