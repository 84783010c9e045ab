"""The ``occworlds`` command line. Each subcommand is a thin shell over a library function."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from tqdm.auto import tqdm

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


def _cmd_synth(args: argparse.Namespace) -> int:
    from .data import SynthConfig, synthesize

    config = SynthConfig(grid_size=tuple(args.grid), voxel_size=args.voxel_size, frames=args.frames)
    index = synthesize(args.out, args.scenes, seed=args.seed, config=config, first_scene=args.first_scene)
    commands = sum(s.arrays["commands"].sum(0) for s in index.scenes)
    print(f"wrote {len(index.scenes)} scenes, {sum(len(s) for s in index.scenes)} frames to {args.out}")
    print(f"commands (right, left, straight): {commands.astype(int).tolist()}; {index.source}")
    return 0


def _cmd_convert_infos(args: argparse.Namespace) -> int:
    from .data import convert_infos

    index = convert_infos(args.infos, args.out, occ_root=args.occ_root)
    print(f"wrote {args.out}/index.json: {len(index.scenes)} scenes, {sum(len(s) for s in index.scenes)} frames")
    missing = index.missing_files()
    if missing:
        print(f"note: {len(missing)} occupancy files are not there yet (e.g. {missing[0]}); see --occ-root")
    return 0


def _cmd_build_index(args: argparse.Namespace) -> int:
    from .data import build_index

    index = build_index(args.dataroot, args.out, version=args.version, occ_root=args.occ_root)
    print(f"wrote {args.out}/index.json: {len(index.scenes)} scenes, {sum(len(s) for s in index.scenes)} frames")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from .data import OccupancyFileError, SceneIndex, read_frame

    index = SceneIndex.load(args.index)
    frames = [(s, t) for s in index.scenes for t in range(len(s))]
    problems = []
    for scene, t in tqdm(frames, desc="checking frames", unit="frame"):
        try:
            read_frame(index.frame_path(scene, t), grid_size=index.grid_size, num_classes=index.grid["num_classes"])
        except OccupancyFileError as error:
            problems.append(str(error))
    for problem in problems[:20]:
        print(problem)
    print(f"{len(index.scenes)} scenes, {len(frames)} frames, {len(problems)} unreadable")
    return 1 if problems else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="occworlds", description="3D occupancy world models for autonomous driving.")
    parser.add_argument("--version", action="version", version=f"occworlds {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    listing = commands.add_parser("list", help="list registered components and model presets")
    listing.add_argument("pattern", nargs="?", help="shell-style filter, e.g. 'cascade*'")
    listing.set_defaults(func=_cmd_list)

    data = commands.add_parser("data", help="datasets: synthesize, convert, index, check").add_subparsers(
        dest="data_command", metavar="DATA_COMMAND", required=True
    )
    synth = data.add_parser("synth", help="generate a synthetic driving dataset in the Occ3D layout")
    synth.add_argument("--scenes", type=int, default=10)
    synth.add_argument("--out", required=True, help="output folder (gts/ and index.json are written there)")
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--first-scene", type=int, default=0, help="number of the first scene (for splits)")
    synth.add_argument("--frames", type=int, default=40, help="frames per scene at 2 Hz")
    synth.add_argument("--grid", type=int, nargs=3, default=[200, 200, 16], metavar=("X", "Y", "Z"))
    synth.add_argument("--voxel-size", type=float, default=0.4)
    synth.set_defaults(func=_cmd_synth)

    convert = data.add_parser("convert-infos", help="an OccWorld / VAD info pickle -> a safe scene index")
    convert.add_argument("infos", help="the .pkl file (read with a restricted unpickler)")
    convert.add_argument("out", help="folder for index.json and index.npz")
    convert.add_argument("--occ-root", default="gts", help="the Occ3D gts folder, relative to OUT or absolute")
    convert.set_defaults(func=_cmd_convert_infos)

    build = data.add_parser("build-index", help="a nuScenes dataroot's tables -> a scene index")
    build.add_argument("--dataroot", required=True)
    build.add_argument("--version", default="v1.0-trainval")
    build.add_argument("--out", required=True)
    build.add_argument("--occ-root", default="gts", help="the Occ3D gts folder, relative to OUT or absolute")
    build.set_defaults(func=_cmd_build_index)

    check = data.add_parser("check", help="read every frame of an index and report the unreadable ones")
    check.add_argument("index", help="the dataset folder or its index.json")
    check.set_defaults(func=_cmd_check)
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
