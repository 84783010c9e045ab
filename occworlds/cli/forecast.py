"""``occworlds forecast``, ``demo`` and ``viz``: forecasts of scenes, and pictures of what is on disk."""

from __future__ import annotations

import argparse

from .command import Command, Handler
from .options import (
    add_crop,
    add_future_commands,
    add_inference,
    fitted,
    inference_precision,
    load_for_inference,
    report_warnings,
)

__all__ = ["COMMANDS"]


def _forecast(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("--checkpoint", required=True, help="a saved world model folder or a zoo name")
    parser.add_argument("--scene", required=True, help="a dataset folder (its first scene) or <dataset>/gts/<scene>")
    parser.add_argument("--out", required=True, help="folder for the forecast frames, trajectory.json and pictures")
    parser.add_argument("--start", type=int, default=0, help="first observed frame")
    parser.add_argument("--history", type=int, default=5, help="observed frames, the current one last (default 5)")
    parser.add_argument("--steps", type=int, default=6, help="future frames at 2 Hz (default 6: 3 s)")
    add_future_commands(parser)
    add_crop(parser, "the scene's dataset")
    add_inference(parser)

    def run(args: argparse.Namespace) -> int:
        from ..forecast import forecast_scene

        model = load_for_inference(args)
        with inference_precision(args, model):
            written = forecast_scene(
                model,
                fitted(args.scene, model) if args.crop else args.scene,
                args.out,
                start=args.start,
                steps=args.steps,
                history=args.history,
                future_commands=args.future_commands,
                progress=True,
            )
        print(f"wrote {len(written['frames'])} forecast frames and {written['trajectory']} to {args.out}")
        return 0

    return run


def _demo(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("--out", default="demo", help="folder for the pictures and the generated scenes")
    parser.add_argument(
        "--model", default="cascadeocc-tiny.synthetic", help="a zoo name, a saved folder or hf-hub:org/name"
    )
    parser.add_argument("--scenes", type=int, default=3, help="synthetic scenes to generate (and to draw)")
    parser.add_argument("--frames", type=int, default=16, help="frames per synthetic scene (at least 11)")
    parser.add_argument("--scene", help="use this dataset folder (Occ3D layout) instead of synthetic scenes")
    parser.add_argument("--crop", action="store_true", help="crop --scene's frames to the model's grid first")
    parser.add_argument("--history", type=int, default=5, help="observed frames, the current one last (default 5)")

    def run(args: argparse.Namespace) -> int:
        from ..demo import run_demo

        options = dict(scenes=args.scenes, scene=args.scene, crop=args.crop, frames=args.frames, history=args.history)
        result = report_warnings(lambda: run_demo(args.out, model=args.model, **options))
        print(result.report.to_markdown())
        print(f"scores: {result.saved} (and .md)")
        print(f"pictures: {len(result.pictures)} files under {result.out}/, e.g.")
        for path in result.pictures[:3]:
            print(f"  {path}")
        print(f"done in {result.seconds:.0f} s")
        return 0

    return run


def _viz(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("path", help="labels.npz, the folder `occworlds forecast` wrote, or a dataset / scene folder")
    parser.add_argument(
        "--out",
        help="a folder (always), or a .png file for a labels.npz; default: PATH.png beside a labels.npz, the "
        "forecast folder itself, ./<scene>-viz for a dataset or scene",
    )

    def run(args: argparse.Namespace) -> int:
        from ..viz.files import render_path

        for path in render_path(args.path, args.out):
            print(f"wrote {path}")
        return 0

    return run


COMMANDS = (
    Command(
        "forecast",
        "forecast one scene and write occupancy and the trajectory",
        "Observe --history frames of a scene from --start, forecast --steps more (2 Hz) with the ego's planned "
        "trajectory, and write them as frames, trajectory.json and pictures.",
        (
            "occworlds forecast --checkpoint cascadeocc-tiny.synthetic --scene data/synthetic-v1/val --out out/fc",
            "occworlds forecast --checkpoint runs/wm/final --scene data/occ3d/gts/scene-0103 --out fc --crop",
        ),
        _forecast,
    ),
    Command(
        "demo",
        "forecast synthetic scenes with the bundled model: a table and pictures",
        "Generate a few synthetic scenes, forecast them with the bundled model (no download), and print its table "
        "against the copy-last and copy-warped references, with pictures of each forecast.",
        ("occworlds demo", "occworlds demo --scene data/occ3d-val --crop --out demo-occ3d"),
        _demo,
    ),
    Command(
        "viz",
        "pictures of a labels.npz, a forecast folder or a dataset scene",
        "Bird's-eye and 3D pictures (and a GIF for a sequence) of any occupancy on disk.",
        ("occworlds viz out/fc", "occworlds viz some/frame/labels.npz --out frame.png"),
        _viz,
    ),
)
