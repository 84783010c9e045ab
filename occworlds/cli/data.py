"""``occworlds data``: make, convert, index, check, crop and count datasets (docs/data.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError
from .command import Command, Handler, add_group
from .options import add_overwrite, add_window, report_warnings

__all__ = ["COMMANDS"]


def _synth(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("--scenes", type=int, default=10, help="how many scenes (default 10)")
    parser.add_argument("--out", required=True, help="output folder (gts/ and index.json are written there)")
    parser.add_argument("--seed", type=int, default=0, help="the world's random seed (default 0)")
    parser.add_argument("--first-scene", type=int, default=0, help="number of the first scene (for splits)")
    parser.add_argument("--frames", type=int, default=40, help="frames per scene at 2 Hz")
    parser.add_argument(
        "--grid", type=int, nargs=3, default=[200, 200, 16], metavar=("X", "Y", "Z"), help="voxels (default Occ3D's)"
    )
    parser.add_argument("--voxel-size", type=float, default=0.4, help="metres per voxel (default 0.4)")
    add_overwrite(parser)

    def run(args: argparse.Namespace) -> int:
        from ..data import SynthConfig, synthesize

        config = SynthConfig(grid_size=tuple(args.grid), voxel_size=args.voxel_size, frames=args.frames)
        index = synthesize(
            args.out, args.scenes, seed=args.seed, config=config, first_scene=args.first_scene, overwrite=args.overwrite
        )
        commands = sum(s.arrays["commands"].sum(0) for s in index.scenes)
        print(f"wrote {len(index.scenes)} scenes, {sum(len(s) for s in index.scenes)} frames to {args.out}")
        print(f"commands (right, left, straight): {commands.astype(int).tolist()}; {index.source}")
        return 0

    return run


def _benchmark(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("name", help="e.g. synthetic-v1 (see docs/results.md)")
    parser.add_argument("--out", help="output folder (default: data/NAME)")
    add_overwrite(parser)

    def run(args: argparse.Namespace) -> int:
        from ..data import get_benchmark

        benchmark = get_benchmark(args.name)
        out = args.out or f"data/{benchmark.name}"
        benchmark.generate(out, overwrite=args.overwrite)
        splits = ", ".join(f"{split} {n} scenes from {first}" for split, (first, n) in benchmark.splits().items())
        print(f"wrote {benchmark.name} to {out}: {splits}, {benchmark.frames} frames each, grid {benchmark.grid_size}")
        return 0

    return run


def _convert_infos(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("infos", help="the .pkl file (read with a restricted unpickler)")
    parser.add_argument("out", help="folder for index.json and index.npz")
    parser.add_argument("--occ-root", default="gts", help="the Occ3D gts folder, relative to OUT or absolute")
    add_overwrite(parser, "index")

    def run(args: argparse.Namespace) -> int:
        from ..data import convert_infos

        index = convert_infos(args.infos, args.out, occ_root=args.occ_root, overwrite=args.overwrite)
        print(f"wrote {args.out}/index.json: {len(index.scenes)} scenes, {sum(len(s) for s in index.scenes)} frames")
        missing = index.missing_files()
        if missing:
            print(f"note: {len(missing)} occupancy files are not there yet (e.g. {missing[0]}); see --occ-root")
        return 0

    return run


def _build_index(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("--dataroot", required=True, help="the nuScenes folder holding the version's tables")
    parser.add_argument("--version", default="v1.0-trainval", help="the tables' folder (default v1.0-trainval)")
    parser.add_argument("--out", required=True, help="folder for index.json and index.npz")
    parser.add_argument("--occ-root", default="gts", help="the Occ3D gts folder, relative to OUT or absolute")
    add_overwrite(parser, "index")

    def run(args: argparse.Namespace) -> int:
        from ..data import build_index

        index = build_index(
            args.dataroot, args.out, version=args.version, occ_root=args.occ_root, overwrite=args.overwrite
        )
        print(f"wrote {args.out}/index.json: {len(index.scenes)} scenes, {sum(len(s) for s in index.scenes)} frames")
        return 0

    return run


def _check(parser: argparse.ArgumentParser) -> Handler:
    from ..data.labels import LABEL_SCHEMES

    parser.add_argument("index", help="the dataset folder or its index.json, or one frame file of any known format")
    parser.add_argument("--model", help="also say whether the data fits this model (a zoo name or a saved folder)")
    parser.add_argument("--labels", choices=LABEL_SCHEMES, help="one frame: check it against this label scheme")
    add_window(parser, "the windows to check the scenes' length for")

    def run(args: argparse.Namespace) -> int:
        from ..data import SceneIndex
        from ..data.check import check_dataset, check_frame

        if args.index.endswith((".npz", ".npy")):  # one frame, not an index
            print("\n".join(check_frame(args.index, args.labels)))
            return 0
        index = SceneIndex.load(args.index)
        expected = None
        if args.model:
            from ..models import from_pretrained

            expected = from_pretrained(args.model).occupancy
        lines, readable = check_dataset(index, expected=expected, model=args.model, window=args.history + args.steps)
        print("\n".join(lines))
        return 0 if readable else 1

    return run


def _convert(parser: argparse.ArgumentParser) -> Handler:
    from ..data.formats import FORMATS
    from ..data.labels import LABEL_SCHEMES

    parser.add_argument("source", help="the source folder or one frame file, or an occworlds dataset to relabel")
    parser.add_argument("out", help="folder for the converted frames and their index")
    parser.add_argument(
        "--from", dest="fmt", choices=FORMATS, help="the source's format (default: detected from its first file)"
    )
    parser.add_argument("--labels", choices=LABEL_SCHEMES, help="map the classes onto this scheme (default: keep)")
    parser.add_argument("--stride", type=int, help="keep every N-th frame (default: what brings it to 2 Hz)")
    parser.add_argument(
        "--poses-from", help="an index of the same frames with their poses (data convert-infos / build-index)"
    )
    add_overwrite(parser)
    return _run_convert


def _run_convert(args: argparse.Namespace) -> int:
    from ..data import SceneIndex
    from ..data.crop import crop_dataset, describe_crop
    from ..data.formats import convert_dataset

    if (Path(args.source) / "index.json").is_file() and args.fmt is None:  # an index: relabel its frames
        index = SceneIndex.load(args.source)
        index = report_warnings(
            lambda: crop_dataset(index, args.out, index.grid_size, labels=args.labels, overwrite=args.overwrite)
        )
        print(f"wrote {args.out}: {len(index.scenes)} scenes relabelled to {index.labels.describe()}")
        for line in describe_crop(index.provenance["crop"])[:1]:
            print(line)
        return 0
    index = convert_dataset(
        args.source,
        args.out,
        fmt=args.fmt,
        labels=args.labels,
        stride=args.stride,
        poses_from=args.poses_from,
        overwrite=args.overwrite,
    )
    made = index.provenance["convert"]
    frames = sum(len(s) for s in index.scenes)
    print(
        f"wrote {args.out}: {len(index.scenes)} scenes, {frames} frames of {made['from']} at "
        f"{index.frame_rate_hz:g} Hz, labels {index.labels.describe()}; poses: {made['poses']}"
    )
    for line in made.get("labels", []):
        print(f"labels: {line}")
    if made["unmatched_frames"]:
        print(f"warning: frames without poses in {args.poses_from}, left out: {', '.join(made['unmatched_frames'])}")
    return 0


def _index_frames(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("folder", help="a folder of <scene>/<token>/labels.npz or of loose .npz frames")
    parser.add_argument("--out", help="folder for index.json and index.npz (default: FOLDER)")
    parser.add_argument("--voxel-size", type=float, default=0.4, help="metres per voxel (default 0.4)")
    add_overwrite(parser, "index")

    def run(args: argparse.Namespace) -> int:
        from ..data import index_frames

        index = index_frames(args.folder, args.out, voxel_size=args.voxel_size, overwrite=args.overwrite)
        frames = sum(len(s) for s in index.scenes)
        print(
            f"wrote {index.root / 'index.json'}: {len(index.scenes)} scenes, {frames} frames of "
            f"{' x '.join(map(str, index.grid_size))}, without ego poses (reconstruction and pictures only)"
        )
        return 0

    return run


def _crop(parser: argparse.ArgumentParser) -> Handler:
    from ..data.crop import MAX_DROPPED
    from ..data.labels import LABEL_SCHEMES

    parser.add_argument("index", help="the source dataset folder or its index.json")
    parser.add_argument("out", help="folder for the cropped frames and their index")
    parser.add_argument("--size", type=int, nargs=3, metavar=("X", "Y", "Z"), help="the window in voxels")
    parser.add_argument("--like", help="take the size, voxels and ground layer from this model (zoo name or folder)")
    parser.add_argument("--voxel-size", type=float, help="resample to voxels of this size first")
    parser.add_argument(
        "--labels", choices=LABEL_SCHEMES, help="map the classes onto this scheme (--like: the model's)"
    )
    parser.add_argument(
        "--max-dropped",
        type=float,
        default=MAX_DROPPED,
        help=f"warn above this fraction of occupied voxels left out of the window's layers (default {MAX_DROPPED})",
    )
    parser.add_argument("--strict", action="store_true", help="refuse the crop, rather than warn, above --max-dropped")
    parser.add_argument(
        "--align",
        choices=["column", "scene"],
        default="column",
        help="with a ground layer: the ground under each column onto it (default), or each scene shifted rigidly",
    )
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--z-offset", type=int, help="the first source layer kept (default 0)")
    where.add_argument("--ground-layer", type=int, help="the layer each scene's road surface should land on")
    add_overwrite(parser)
    return _run_crop


def _run_crop(args: argparse.Namespace) -> int:
    from ..data.crop import crop_dataset, describe_crop

    size, ground, voxel, labels, reference = args.size, args.ground_layer, args.voxel_size, args.labels, None
    if args.like:
        from ..data.labels import scheme_of_spec
        from ..models import from_pretrained

        spec = from_pretrained(args.like).occupancy
        size, voxel, labels = size or list(spec.grid_size), voxel or spec.voxel_size, labels or scheme_of_spec(spec)
        if ground is None and args.z_offset is None and spec.ground_layer is not None:
            ground, reference = spec.ground_layer, spec.point_cloud_range
    if size is None:
        raise InputError("Give the window's --size X Y Z, or --like MODEL to take a model's grid.")
    options = dict(z_offset=args.z_offset, ground_layer=ground, voxel_size=voxel, labels=labels, align=args.align)
    index = report_warnings(
        lambda: crop_dataset(
            args.index,
            args.out,
            tuple(size),
            reference_range=reference,
            max_dropped=args.max_dropped,
            strict=args.strict,
            overwrite=args.overwrite,
            **options,
        )
    )
    print(f"wrote {args.out}: {len(index.scenes)} scenes at {' x '.join(map(str, size))}; {index.source}")
    for line in describe_crop(index.provenance["crop"]):
        print(line)
    return 0


def _stats(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("index", help="the dataset folder or its index.json")
    parser.add_argument("--power", type=float, default=0.5, help="weights (f_max / f) ** POWER (default 0.5)")

    def run(args: argparse.Namespace) -> int:
        from ..contract import OCC3D_CLASS_NAMES
        from ..data import SceneIndex, balanced_class_weights, class_frequencies

        index = SceneIndex.load(args.index)
        frequencies = class_frequencies(index)
        weights = balanced_class_weights(frequencies, args.power)
        names = index.grid.get("class_names", OCC3D_CLASS_NAMES)
        print(f"{'class':<22} {'voxels (%)':>11} {'weight':>8}")
        for name, f, w in zip(names, frequencies, weights):
            print(f"{name:<22} {100 * f:>11.4f} {w:>8.2f}")
        print(f"\n# for a tokenizer recipe: (f_max / f) ** {args.power}, from {index.root}")
        print(f"class_weights: [{', '.join(f'{w:g}' for w in weights)}]")
        return 0

    return run


DATA = (
    Command(
        "synth",
        "generate a synthetic driving dataset in the Occ3D layout",
        "Scenes of occworlds' synthetic driving world (roads, cars, walkers, an ego that follows a plan), written "
        "as Occ3D frames with their poses and commands. Nothing is downloaded.",
        ("occworlds data synth --scenes 4 --out data/mini", "occworlds data synth --grid 64 64 8 --out data/tiny"),
        _synth,
    ),
    Command(
        "benchmark",
        "generate a named, versioned synthetic benchmark (train/ and val/)",
        "A named benchmark's fixed splits, seeds and grid (synthetic-v1: the docs' tables), so that two people's "
        "numbers are on the same data.",
        ("occworlds data benchmark synthetic-v1 --out data/synthetic-v1",),
        _benchmark,
    ),
    Command(
        "convert-infos",
        "an OccWorld / VAD info pickle -> a safe scene index",
        "Read OccWorld's nuscenes_infos_*.pkl with a restricted unpickler (plain data only) and write the poses "
        "and commands as index.json and index.npz, next to the Occ3D gts folder.",
        ("occworlds data convert-infos nuscenes_infos_val_temporal_v3_scene.pkl data/occ3d-val --occ-root ../gts",),
        _convert_infos,
    ),
    Command(
        "build-index",
        "a nuScenes dataroot's tables -> a scene index",
        "Build the scene index (poses, commands) from the nuScenes tables themselves, without OccWorld's pickles.",
        ("occworlds data build-index --dataroot /data/nuscenes --out data/occ3d --occ-root /data/occ3d/gts",),
        _build_index,
    ),
    Command(
        "check",
        "read every frame of an index, report the unreadable ones, the grid and the ground layer",
        "Read a dataset as training would and say what is wrong before a run does: unreadable frames, scenes too "
        "short for a window, a grid or labels that do not fit a model. One frame file is checked on its own.",
        ("occworlds data check data/synthetic-v1/val --model cascadeocc-tiny.synthetic", "occworlds data check f.npz"),
        _check,
    ),
    Command(
        "convert",
        "a dataset of a public format (or an index, to relabel) -> an occworlds index (docs/data.md)",
        "Occ3D, OpenOcc, SurroundOcc, Waymo and other layouts (detected from the first file, or --from) to an "
        "occworlds dataset, optionally relabelled onto another scheme and thinned to 2 Hz.",
        (
            "occworlds data convert /data/openocc data/openocc --poses-from data/occ3d",
            "occworlds data convert a b --labels occ3d",
        ),
        _convert,
    ),
    Command(
        "index-frames",
        "index a folder of bare labels.npz frames (no poses needed)",
        "An index of frames that come without poses, for reconstruction and pictures (forecasting needs poses).",
        ("occworlds data index-frames my_frames/",),
        _index_frames,
    ),
    Command(
        "crop",
        "a dataset cropped to another grid, centred on the ego (docs/data.md)",
        "Crop (and resample, relabel, align the road of) a dataset to another grid, or to a model's with --like. "
        "What the window leaves out is reported, and refused above --max-dropped with --strict.",
        ("occworlds data crop data/occ3d data/occ3d-64 --like cascadeocc-tiny.synthetic",),
        _crop,
    ),
    Command(
        "stats",
        "class frequencies of a dataset and balanced cross-entropy weights",
        "How often each class occurs, and the class weights (f_max / f) ** POWER to paste into a tokenizer recipe.",
        ("occworlds data stats data/synthetic-v1/train --power 0.5",),
        _stats,
    ),
)

COMMANDS = (
    Command(
        "data",
        "datasets: synthesize, convert, index, check, crop",
        "Everything that makes or inspects a dataset; every command writes an occworlds index (docs/data.md).",
        ("occworlds data benchmark synthetic-v1", "occworlds data check data/synthetic-v1/val"),
        lambda parser: add_group(parser, "data_command", DATA),
    ),
)
