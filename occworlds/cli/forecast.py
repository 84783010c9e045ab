"""``occworlds forecast``, ``demo``, ``viz`` and ``view``: forecasts of scenes, and pictures and the 3D
viewer of what is on disk."""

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
        print(f"pictures: {len(result.pictures)} files under {result.out}/, the first scene's:")
        for path in [p for p in result.pictures if p.parent == result.pictures[0].parent]:
            print(f"  {path}")
        print("open view.html in a browser to turn the forecast in 3D (no network needed)")
        print(f"done in {result.seconds:.0f} s")
        return 0

    return run


def _viz(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("path", help="labels.npz, the folder `occworlds forecast` wrote, or a dataset / scene folder")
    parser.add_argument(
        "--out",
        help="a folder (always), or a .png / .svg / .pdf file for a frame; default: PATH.png beside a frame, the "
        "forecast folder itself, ./<scene>-viz for a dataset or scene",
    )
    parser.add_argument("--format", choices=("png", "svg", "pdf"), default="png", help="the figures' format")
    parser.add_argument("--dpi", type=float, default=150, help="pixels per inch of PNG figures (default 150)")
    parser.add_argument("--no-video", action="store_true", help="write the GIF but no MP4")

    def run(args: argparse.Namespace) -> int:
        from ..viz.files import render_path

        for path in render_path(args.path, args.out, suffix=f".{args.format}", dpi=args.dpi, video=not args.no_video):
            print(f"wrote {path}")
        return 0

    return run


def _view(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("path", help="labels.npz (any known format), a forecast folder, or a dataset / scene folder")
    parser.add_argument(
        "--out", help="the .html file; default: PATH.html beside a frame, view.html in a forecast, ./<scene>.html"
    )
    parser.add_argument("--screenshot", help="also write a PNG of the view, drawn by a headless Chromium")

    def run(args: argparse.Namespace) -> int:
        from ..viz.files import view_path

        page = view_path(args.path, args.out)
        print(f"wrote {page} ({page.stat().st_size / 1e6:.1f} MB): open it in a browser, no network needed")
        if args.screenshot:
            from ..viz.browser import Browser

            with Browser() as browser:
                browser.open(page)
                browser.screenshot(args.screenshot)
            print(f"wrote {args.screenshot}")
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
        "Bird's-eye views in metres, 3D views, cuts and forecast panels with legends (PNG, SVG or PDF), and a GIF "
        "and an MP4 of a scene or a forecast, for any occupancy on disk.",
        (
            "occworlds viz out/fc",
            "occworlds viz some/frame/labels.npz --out frame.pdf",
            "occworlds viz out/fc --format svg",
        ),
        _viz,
    ),
    Command(
        "view",
        "a 3D viewer of a frame, a forecast or a scene, in one HTML file",
        "Write one self-contained HTML file (three.js inlined, no network) to orbit the voxels, scrub through the "
        "times and compare the forecast with the truth, with per-class toggles and the ego's trajectories.",
        ("occworlds view out/fc", "occworlds view data/occ3d/gts/scene-0103/<token>/labels.npz --out frame.html"),
        _view,
    ),
)
