"""``occworlds eval``: the papers' tables for a trained model or a reference row (docs/evaluation.md)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ..errors import InputError
from .command import Command, Handler
from .options import (
    add_crop,
    add_future_commands,
    add_inference,
    add_window,
    fitted,
    inference_precision,
    load_for_inference,
)

__all__ = ["COMMANDS"]

if TYPE_CHECKING:
    from ..metrics import EvaluationReport


def _arguments(parser: argparse.ArgumentParser) -> Handler:
    from ..evaluation import MASKS
    from ..metrics.planning import PLANNING_TARGETS

    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--checkpoint", help="a saved model folder (e.g. <run>/final), a zoo name or hf-hub:org/name")
    what.add_argument(
        "--baseline",
        choices=["copy-last", "copy-warped", "past-motion", "warp+agents-cv"],  # models.baselines.BASELINES
        help="evaluate a reference row instead of a model: the last frame copied; warped by the true ego motion; "
        "moved by the ego's and every agent's last observed motion; warped by the true ego motion with the agents "
        "at their last observed motion (docs/evaluation.md)",
    )
    parser.add_argument(
        "--task", choices=["recon", "forecast", "plan"], default="forecast", help="which table (default: forecast)"
    )
    parser.add_argument("--data", required=True, help="the evaluation dataset folder")
    parser.add_argument("--limit", type=int, help="evaluate only the first N windows")
    parser.add_argument(
        "--mask", choices=MASKS, default="none", help="score only the voxels inside mask_camera or mask_lidar"
    )
    add_window(parser, "the forecasting windows")
    parser.add_argument(
        "--no-planning",
        action="store_true",
        help="score occupancy only, on every window to each scene's last frame (default: planning where every "
        "window has the frame after it, else occupancy only)",
    )
    add_future_commands(parser)
    parser.add_argument(
        "--trajectory",
        choices=["planned", "ground_truth"],
        default="planned",
        help="the ego steps a model is fed after each forecast frame: its own plan (default), or the true ones "
        "(DOME's 'GT trajectory' setting, not comparable with planned rows)",
    )
    parser.add_argument(
        "--occworld-windows",
        action="store_true",
        help="exactly OccWorld's traverse: T - 12 windows per scene of T frames (default: T - 11, every window "
        "whose next frame exists)",
    )
    parser.add_argument(
        "--planning-target",
        choices=PLANNING_TARGETS,
        default="occworld",
        help="ground-truth trajectory: OccWorld's unrotated sum of steps (default, as published) or the exact "
        "composed poses",
    )
    parser.add_argument(
        "--no-references",
        action="store_true",
        help="skip the reference rows under the model's (copy-last, copy-warped and the setting's strongest copy)",
    )
    parser.add_argument("--name", help="the row's label (default: the model's name, or the reference's)")
    add_crop(parser, "the data")
    parser.add_argument("--json", help="also write the report here (and its tables as .md)")
    add_inference(parser)
    return _evaluate


def _evaluate(args: argparse.Namespace) -> int:
    from ..data import OccupancyWindows
    from ..evaluation import (
        evaluate_forecasting,
        evaluate_reconstruction,
        evaluate_references,
        forecast_windows,
        references_for,
    )
    from ..models import WorldModel

    if args.baseline and args.task == "recon":
        raise InputError(f"--baseline {args.baseline} forecasts; it has no reconstruction (use --task forecast).")
    model = None if args.baseline else load_for_inference(args)
    if args.crop and model is None:
        raise InputError("--crop fits the data to a model's grid: give --checkpoint (a reference row needs no crop).")
    name = args.name or (args.baseline if model is None else getattr(model, "name", None) or model.registered_name)
    data = fitted(args.data, model) if args.crop else args.data
    if args.task == "recon":
        tokenizer = model.tokenizer if isinstance(model, WorldModel) else model
        windows = OccupancyWindows(data, 1, mode="sequential", next_frame=False)
        with inference_precision(args, model):
            report = evaluate_reconstruction(tokenizer, windows, mask=args.mask, limit=args.limit, name=name)
        print(report.to_markdown())
        return _saved(report, args.json)
    if model is not None and not isinstance(model, WorldModel):
        raise InputError(f"{args.checkpoint} is a tokenizer; --task {args.task} needs a world model.")
    if args.task == "plan" and args.no_planning:
        raise InputError("--task plan scores the planning that --no-planning turns off: drop one of them.")
    planning = False if args.no_planning else True if args.task == "plan" else None
    windows = forecast_windows(
        data, history=args.history, steps=args.steps, planning=planning, occworld_windows=args.occworld_windows
    )
    protocol = dict(
        history=args.history,
        steps=args.steps,
        mask=args.mask,
        limit=args.limit,
        future_commands=args.future_commands,
        planning_target=args.planning_target,
    )
    if model is None:
        (report,) = evaluate_references(windows, (args.baseline,), **protocol)
    else:
        with inference_precision(args, model):
            report = evaluate_forecasting(model, windows, name=name, trajectory=args.trajectory, **protocol)
        if not args.no_references:  # every table reads a model against them
            report.references = evaluate_references(
                windows, references_for(args.trajectory), progress=False, **protocol
            )
    if args.task == "plan":
        report.forecasting = None
    print(report.to_markdown())
    return _saved(report, args.json)


def _saved(report: EvaluationReport, path: str | None) -> int:
    if path:
        print(f"wrote {report.save(path)}")
    return 0


COMMANDS = (
    Command(
        "eval",
        "the papers' tables for a trained model (or a reference row), read against the references",
        "Score a model as OccWorld and CascadeOcc do: reconstruction (--task recon), forecasting IoU / mIoU at "
        "1, 2, 3 s, planning L2 and collisions (--task plan), each with its 95 % interval over scenes, under "
        "the copy-last and copy-warped rows and the differences that are beyond chance.",
        (
            "occworlds eval --checkpoint cascadeocc-tiny.synthetic --data data/synthetic-v1/val",
            "occworlds eval --checkpoint runs/wm/final --data data/occ3d-val --task plan --json report.json",
            "occworlds eval --baseline copy-warped --data data/synthetic-v1/val",
        ),
        _arguments,
    ),
)
