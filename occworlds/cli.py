"""The ``occworlds`` command line. Each subcommand is a thin shell over a library function."""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
from collections.abc import Sequence
from typing import Any

import torch

from ._utils import printable
from ._version import __version__
from .data.crop import MAX_DROPPED
from .data.formats import FORMATS
from .data.labels import LABEL_SCHEMES
from .evaluation import MASKS
from .metrics.planning import PLANNING_TARGETS
from .precision import PRECISIONS, autocast, exact_arithmetic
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
        providers = {name: component_entry(kind, name).provider for name in names}
        width = max((len(n) for n in names), default=0)
        provider_width = max((len(p) for p in providers.values()), default=0)
        for name in names:
            print(f"  {name:<{width}}  {providers[name]:<{provider_width}}  {_summary(kind, name)}".rstrip())
    for failure in plugin_failures().values():
        print(f"warning: {failure}", file=sys.stderr)
    return 0


def _cmd_synth(args: argparse.Namespace) -> int:
    from .data import SynthConfig, synthesize

    config = SynthConfig(grid_size=tuple(args.grid), voxel_size=args.voxel_size, frames=args.frames)
    index = synthesize(
        args.out, args.scenes, seed=args.seed, config=config, first_scene=args.first_scene, overwrite=args.overwrite
    )
    commands = sum(s.arrays["commands"].sum(0) for s in index.scenes)
    print(f"wrote {len(index.scenes)} scenes, {sum(len(s) for s in index.scenes)} frames to {args.out}")
    print(f"commands (right, left, straight): {commands.astype(int).tolist()}; {index.source}")
    return 0


def _cmd_benchmark_data(args: argparse.Namespace) -> int:
    from .data import get_benchmark

    benchmark = get_benchmark(args.name)
    out = args.out or f"data/{benchmark.name}"
    benchmark.generate(out, overwrite=args.overwrite)
    splits = ", ".join(f"{split} {count} scenes from {first}" for split, (first, count) in benchmark.splits().items())
    print(f"wrote {benchmark.name} to {out}: {splits}, {benchmark.frames} frames each, grid {benchmark.grid_size}")
    return 0


def _cmd_convert_infos(args: argparse.Namespace) -> int:
    from .data import convert_infos

    index = convert_infos(args.infos, args.out, occ_root=args.occ_root, overwrite=args.overwrite)
    print(f"wrote {args.out}/index.json: {len(index.scenes)} scenes, {sum(len(s) for s in index.scenes)} frames")
    missing = index.missing_files()
    if missing:
        print(f"note: {len(missing)} occupancy files are not there yet (e.g. {missing[0]}); see --occ-root")
    return 0


def _cmd_build_index(args: argparse.Namespace) -> int:
    from .data import build_index

    index = build_index(args.dataroot, args.out, version=args.version, occ_root=args.occ_root, overwrite=args.overwrite)
    print(f"wrote {args.out}/index.json: {len(index.scenes)} scenes, {sum(len(s) for s in index.scenes)} frames")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from .data import SceneIndex
    from .data.check import check_dataset, check_frame

    if args.index.endswith((".npz", ".npy")):  # one frame, not an index
        print("\n".join(check_frame(args.index, args.labels)))
        return 0
    index = SceneIndex.load(args.index)
    expected = None
    if args.model:
        from .hub import from_pretrained

        expected = from_pretrained(args.model).occupancy
    lines, readable = check_dataset(index, expected=expected, model=args.model, window=args.history + args.steps)
    print("\n".join(lines))
    return 0 if readable else 1


def _cmd_convert(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .data.crop import crop_dataset, describe_crop
    from .data.formats import convert_dataset

    if (Path(args.source) / "index.json").is_file() and args.fmt is None:  # an index: relabel its frames
        from .data import SceneIndex

        index = SceneIndex.load(args.source)
        index = _report_warnings(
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


def _cmd_index_frames(args: argparse.Namespace) -> int:
    from .data import index_frames

    index = index_frames(args.folder, args.out, voxel_size=args.voxel_size, overwrite=args.overwrite)
    frames = sum(len(s) for s in index.scenes)
    print(
        f"wrote {index.root / 'index.json'}: {len(index.scenes)} scenes, {frames} frames of "
        f"{' x '.join(map(str, index.grid_size))}, without ego poses (reconstruction and pictures only)"
    )
    return 0


def _report_warnings(make: Any) -> Any:
    """`make()`, its warnings printed as ``warning:`` lines (the library's crop warns; the CLI says it)."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = make()
    for warning in caught:
        print(f"warning: {printable(str(warning.message))}", file=sys.stderr)
    return result


def _cmd_crop(args: argparse.Namespace) -> int:
    from .data.crop import crop_dataset, describe_crop

    size, ground, voxel, labels, reference = args.size, args.ground_layer, args.voxel_size, args.labels, None
    if args.like:
        from .data.labels import scheme_of_spec
        from .hub import from_pretrained

        spec = from_pretrained(args.like).occupancy
        size, voxel, labels = size or list(spec.grid_size), voxel or spec.voxel_size, labels or scheme_of_spec(spec)
        if ground is None and args.z_offset is None and spec.ground_layer is not None:
            ground, reference = spec.ground_layer, spec.point_cloud_range
    if size is None:
        raise ValueError("Give the window's --size X Y Z, or --like MODEL to take a model's grid.")
    index = _report_warnings(
        lambda: crop_dataset(
            args.index,
            args.out,
            tuple(size),
            z_offset=args.z_offset,
            ground_layer=ground,
            voxel_size=voxel,
            labels=labels,
            align=args.align,
            reference_range=reference,
            max_dropped=args.max_dropped,
            strict=args.strict,
            overwrite=args.overwrite,
        )
    )
    print(f"wrote {args.out}: {len(index.scenes)} scenes at {' x '.join(map(str, size))}; {index.source}")
    for line in describe_crop(index.provenance["crop"]):
        print(line)
    return 0


def _cmd_stats(args: argparse.Namespace) -> int:
    from .contract import OCC3D_CLASS_NAMES
    from .data import SceneIndex, balanced_class_weights, class_frequencies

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


def _cmd_train(args: argparse.Namespace) -> int:
    from .train import Trainer, TrainingError, load_recipe

    config = load_recipe(args.config, args.set, out=args.out)
    if config.stage != args.stage:
        raise TrainingError(
            f"{args.config} is a {config.stage!r} recipe, not a {args.stage!r} one: "
            f"run `occworlds train {config.stage}`."
        )
    trainer = Trainer(
        config,
        tokenizer=getattr(args, "tokenizer", None),
        resume=args.resume,
        allow_recipe_change=args.allow_recipe_change,
        device=args.device,
    )
    summary = trainer.fit()
    if trainer.ctx.main:
        print(summary.table())
    return 0


def _load_for_inference(args: argparse.Namespace) -> torch.nn.Module:
    """The checkpoint on --device (default: CUDA when available), in eval mode."""
    from .hub import from_pretrained

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    return from_pretrained(args.checkpoint).to(device).eval()


FITTED_PREFIX = "occworlds-crop-"  # the temporary datasets of --crop, named with their process id


def _fitted(path: str, model: torch.nn.Module) -> str:
    """`path`'s dataset fitted to `model` (``data crop --like``: its labels, voxels, grid and road layer) in a
    temporary folder, removed at exit, what the crop left out said on stderr; `path` itself for a scene
    folder, mapped there."""
    import atexit
    import shutil
    import tempfile
    from pathlib import Path

    from ._io import sweep_stale, temporary_name
    from .data import locate_scene
    from .data.crop import crop_like, describe_crop

    index, scene = locate_scene(path)
    temp = Path(tempfile.gettempdir())
    sweep_stale(temp, FITTED_PREFIX)  # what a killed run left: its process is gone
    out = temp / temporary_name(FITTED_PREFIX)
    atexit.register(shutil.rmtree, out, ignore_errors=True)
    fitted = _report_warnings(lambda: crop_like(index, out, model.occupancy, progress=False))
    for line in describe_crop(fitted.provenance["crop"]):
        print(f"--crop: {line}", file=sys.stderr)
    return str(out if (Path(path) / "index.json").is_file() else out / "gts" / index.scenes[scene].name)


def _inference_precision(args: argparse.Namespace, model: torch.nn.Module | None) -> Any:
    device = "cpu" if model is None else next(model.parameters()).device
    stack = contextlib.ExitStack()
    stack.enter_context(autocast(device, args.precision))
    stack.enter_context(exact_arithmetic(args.exact_arithmetic))
    return stack


def _add_future_commands(parser: argparse.ArgumentParser, default: str) -> None:
    parser.add_argument(
        "--future-commands",
        choices=["ground_truth", "hold"],
        default=default,
        help=f"the command of each future step: the true one (OccWorld) or the current one held (default: {default})",
    )


def _add_inference_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", help="cpu, cuda, cuda:1 ... (default: CUDA when available)")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help="autocast dtype (fp16: CUDA only)")
    parser.add_argument(
        "--exact-arithmetic",
        action="store_true",
        help="OccWorld's formulas, for bit-level parity with the official code (slower; docs/tokenizers.md)",
    )


def _cmd_eval(args: argparse.Namespace) -> int:
    from .data import OccupancyWindows
    from .evaluation import (
        REFERENCES,
        evaluate_forecasting,
        evaluate_reconstruction,
        evaluate_references,
        forecast_windows,
    )
    from .models import WorldModel

    if args.baseline and args.task == "recon":
        raise ValueError(f"--baseline {args.baseline} forecasts; it has no reconstruction (use --task forecast).")
    model = None if args.baseline else _load_for_inference(args)
    if args.crop and model is None:
        raise ValueError("--crop fits the data to a model's grid: give --checkpoint (a reference row needs no crop).")
    data = _fitted(args.data, model) if args.crop else args.data
    if args.task == "recon":
        tokenizer = model.tokenizer if isinstance(model, WorldModel) else model
        windows = OccupancyWindows(data, 1, mode="sequential", next_frame=False)
        with _inference_precision(args, model):
            report = evaluate_reconstruction(tokenizer, windows, mask=args.mask, limit=args.limit, name=args.name)
    else:
        if model is not None and not isinstance(model, WorldModel):
            raise ValueError(f"{args.checkpoint} is a tokenizer; --task {args.task} needs a world model.")
        if args.task == "plan" and args.no_planning:
            raise ValueError("--task plan scores the planning that --no-planning turns off: drop one of them.")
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
            with _inference_precision(args, model):
                report = evaluate_forecasting(model, windows, name=args.name, trajectory=args.trajectory, **protocol)
            if not args.no_references:  # every table reads a model against them
                report.references = evaluate_references(windows, REFERENCES, progress=False, **protocol)
        if args.task == "plan":
            report.forecasting = None
    print(report.to_markdown())
    if args.json:
        print(f"wrote {report.save(args.json)}")
    return 0


def _cmd_forecast(args: argparse.Namespace) -> int:
    from .forecast import forecast_scene

    model = _load_for_inference(args)
    with _inference_precision(args, model):
        written = forecast_scene(
            model,
            _fitted(args.scene, model) if args.crop else args.scene,
            args.out,
            start=args.start,
            steps=args.steps,
            history=args.history,
            future_commands=args.future_commands,
            progress=True,
        )
    print(f"wrote {len(written['frames'])} forecast frames and {written['trajectory']} to {args.out}")
    return 0


def _cmd_zoo_list(args: argparse.Namespace) -> int:
    from .zoo import default_zoo

    zoo = default_zoo()
    rows = [("name", "kind", "architecture", "grid", "weights")]
    for name in zoo.names():
        e = zoo.entry(name)
        rows.append((name, e.kind, e.preset or "custom", e.grid, e.where))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
    return 0


def _cmd_zoo_info(args: argparse.Namespace) -> int:
    import json

    from .zoo import default_zoo

    print(json.dumps(default_zoo().describe(args.name), indent=2))
    return 0


def _cmd_zoo_download(args: argparse.Namespace) -> int:
    from .hub import resolve

    path = resolve(args.name, cache_dir=args.cache_dir, force_download=args.force)  # weights and config.json
    print(f"{args.name}: {path} (sha256 verified)")
    return 0


def _cmd_convert_occworld(args: argparse.Namespace) -> int:
    from .convert import import_occworld

    out = import_occworld(args.checkpoint, args.out)
    print(f"wrote {out}: load it with occworlds.from_pretrained({str(out)!r})")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    result = _report_warnings(
        lambda: run_demo(
            args.out,
            model=args.model,
            scenes=args.scenes,
            scene=args.scene,
            crop=args.crop,
            frames=args.frames,
            history=args.history,
        )
    )
    print(result.report.to_markdown())
    print(f"scores: {result.saved} (and .md)")
    print(f"pictures: {len(result.pictures)} files under {result.out}/, e.g.")
    for path in result.pictures[:3]:
        print(f"  {path}")
    print(f"done in {result.seconds:.0f} s")
    return 0


def _cmd_viz(args: argparse.Namespace) -> int:
    from .viz.files import render_path

    written = render_path(args.path, args.out)
    for path in written:
        print(f"wrote {path}")
    return 0


def _add_overwrite(parser: argparse.ArgumentParser, what: str = "dataset") -> None:
    replaced = "an index already there" if what == "index" else "OUT whole where it holds anything"
    parser.add_argument("--overwrite", action="store_true", help=f"replace {replaced} (default: refuse)")


def _add_window(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--history", type=int, default=5, help=f"observed frames of {what} (default 5)")
    parser.add_argument("--steps", type=int, default=6, help=f"forecast frames of {what} (default 6: 3 s)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="occworlds", description="3D occupancy world models for autonomous driving.")
    parser.add_argument("--version", action="version", version=f"occworlds {__version__}")
    parser.add_argument(
        "--traceback",
        "--debug",
        action="store_true",
        help="show the full traceback of an error (also with OCCWORLDS_DEBUG=1)",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    listing = commands.add_parser(
        "list", help="list registered components and model presets, with the package that provides each"
    )
    listing.add_argument("pattern", nargs="?", help="shell-style filter, e.g. 'cascade*'")
    listing.set_defaults(func=_cmd_list)

    data = commands.add_parser("data", help="datasets: synthesize, convert, index, check").add_subparsers(
        dest="data_command", metavar="DATA_COMMAND", required=True
    )
    synth = data.add_parser("synth", help="generate a synthetic driving dataset in the Occ3D layout")
    synth.add_argument("--scenes", type=int, default=10, help="how many scenes (default 10)")
    synth.add_argument("--out", required=True, help="output folder (gts/ and index.json are written there)")
    synth.add_argument("--seed", type=int, default=0, help="the world's random seed (default 0)")
    synth.add_argument("--first-scene", type=int, default=0, help="number of the first scene (for splits)")
    synth.add_argument("--frames", type=int, default=40, help="frames per scene at 2 Hz")
    synth.add_argument(
        "--grid", type=int, nargs=3, default=[200, 200, 16], metavar=("X", "Y", "Z"), help="voxels (default Occ3D's)"
    )
    synth.add_argument("--voxel-size", type=float, default=0.4, help="metres per voxel (default 0.4)")
    _add_overwrite(synth)
    synth.set_defaults(func=_cmd_synth)
    bench = data.add_parser("benchmark", help="generate a named, versioned synthetic benchmark (train/ and val/)")
    bench.add_argument("name", help="e.g. synthetic-v1 (see docs/results.md)")
    bench.add_argument("--out", help="output folder (default: data/NAME)")
    _add_overwrite(bench)
    bench.set_defaults(func=_cmd_benchmark_data)

    convert = data.add_parser("convert-infos", help="an OccWorld / VAD info pickle -> a safe scene index")
    convert.add_argument("infos", help="the .pkl file (read with a restricted unpickler)")
    convert.add_argument("out", help="folder for index.json and index.npz")
    convert.add_argument("--occ-root", default="gts", help="the Occ3D gts folder, relative to OUT or absolute")
    _add_overwrite(convert, "index")
    convert.set_defaults(func=_cmd_convert_infos)

    build = data.add_parser("build-index", help="a nuScenes dataroot's tables -> a scene index")
    build.add_argument("--dataroot", required=True, help="the nuScenes folder holding the version's tables")
    build.add_argument("--version", default="v1.0-trainval", help="the tables' folder (default v1.0-trainval)")
    build.add_argument("--out", required=True, help="folder for index.json and index.npz")
    build.add_argument("--occ-root", default="gts", help="the Occ3D gts folder, relative to OUT or absolute")
    _add_overwrite(build, "index")
    build.set_defaults(func=_cmd_build_index)

    check = data.add_parser(
        "check", help="read every frame of an index, report the unreadable ones, the grid and the ground layer"
    )
    check.add_argument("index", help="the dataset folder or its index.json, or one frame file of any known format")
    check.add_argument("--model", help="also say whether the data fits this model (a zoo name or a saved folder)")
    check.add_argument("--labels", choices=LABEL_SCHEMES, help="one frame: check it against this label scheme")
    _add_window(check, "the windows to check the scenes' length for")
    check.set_defaults(func=_cmd_check)

    convert = data.add_parser(
        "convert", help="a dataset of a public format (or an index, to relabel) -> an occworlds index (docs/data.md)"
    )
    convert.add_argument("source", help="the source folder or one frame file, or an occworlds dataset to relabel")
    convert.add_argument("out", help="folder for the converted frames and their index")
    convert.add_argument(
        "--from", dest="fmt", choices=FORMATS, help="the source's format (default: detected from its first file)"
    )
    convert.add_argument("--labels", choices=LABEL_SCHEMES, help="map the classes onto this scheme (default: keep)")
    convert.add_argument("--stride", type=int, help="keep every N-th frame (default: what brings it to 2 Hz)")
    convert.add_argument(
        "--poses-from", help="an index of the same frames with their poses (data convert-infos / build-index)"
    )
    _add_overwrite(convert)
    convert.set_defaults(func=_cmd_convert)

    frames = data.add_parser("index-frames", help="index a folder of bare labels.npz frames (no poses needed)")
    frames.add_argument("folder", help="a folder of <scene>/<token>/labels.npz or of loose .npz frames")
    frames.add_argument("--out", help="folder for index.json and index.npz (default: FOLDER)")
    frames.add_argument("--voxel-size", type=float, default=0.4, help="metres per voxel (default 0.4)")
    _add_overwrite(frames, "index")
    frames.set_defaults(func=_cmd_index_frames)

    crop = data.add_parser("crop", help="a dataset cropped to another grid, centred on the ego (docs/data.md)")
    crop.add_argument("index", help="the source dataset folder or its index.json")
    crop.add_argument("out", help="folder for the cropped frames and their index")
    crop.add_argument("--size", type=int, nargs=3, metavar=("X", "Y", "Z"), help="the window in voxels")
    crop.add_argument("--like", help="take the size, voxels and ground layer from this model (zoo name or folder)")
    crop.add_argument("--voxel-size", type=float, help="resample to voxels of this size first")
    crop.add_argument("--labels", choices=LABEL_SCHEMES, help="map the classes onto this scheme (--like: the model's)")
    crop.add_argument(
        "--max-dropped",
        type=float,
        default=MAX_DROPPED,
        help=f"warn above this fraction of occupied voxels left out of the window's layers (default {MAX_DROPPED})",
    )
    crop.add_argument("--strict", action="store_true", help="refuse the crop, rather than warn, above --max-dropped")
    crop.add_argument(
        "--align",
        choices=["column", "scene"],
        default="column",
        help="with a ground layer: the ground under each column onto it (default), or each scene shifted rigidly",
    )
    where = crop.add_mutually_exclusive_group()
    where.add_argument("--z-offset", type=int, help="the first source layer kept (default 0)")
    where.add_argument("--ground-layer", type=int, help="the layer each scene's road surface should land on")
    _add_overwrite(crop)
    crop.set_defaults(func=_cmd_crop)

    stats = data.add_parser("stats", help="class frequencies of a dataset and balanced cross-entropy weights")
    stats.add_argument("index", help="the dataset folder or its index.json")
    stats.add_argument("--power", type=float, default=0.5, help="weights (f_max / f) ** POWER (default 0.5)")
    stats.set_defaults(func=_cmd_stats)

    train = commands.add_parser("train", help="train a tokenizer, then a world model").add_subparsers(
        dest="stage", metavar="STAGE", required=True
    )
    for stage, help_ in (
        ("tokenizer", "stage 1: reconstruction"),
        ("world-model", "stage 2: forecasting (tokenizer frozen)"),
    ):
        sub = train.add_parser(stage, help=help_)
        sub.add_argument(
            "--config", required=True, help="a recipe (YAML or JSON), e.g. recipes/synthetic-v1/tokenizer.yaml"
        )
        sub.add_argument(
            "--set", action="append", default=[], metavar="KEY=VALUE", help="override a field, e.g. optim.lr=5e-4"
        )
        sub.add_argument("--out", help="run folder (overrides the recipe's `out`)")
        sub.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in the run folder")
        sub.add_argument(
            "--allow-recipe-change",
            action="store_true",
            help="resume even if the recipe now trains differently (the card records both values)",
        )
        sub.add_argument("--device", help="cpu, cuda, cuda:1 ... (default: CUDA when available)")
        if stage == "world-model":
            sub.add_argument("--tokenizer", required=True, help="the trained tokenizer: <tokenizer run>/final")
        sub.set_defaults(func=_cmd_train)

    evaluate = commands.add_parser(
        "eval", help="the papers' tables for a trained model (or a reference row), read against the references"
    )
    what = evaluate.add_mutually_exclusive_group(required=True)
    what.add_argument("--checkpoint", help="a saved model folder (e.g. <run>/final), a zoo name or hf-hub:org/name")
    what.add_argument(
        "--baseline",
        choices=["copy-last", "copy-warped"],
        help="evaluate a reference row instead of a model: the last frame copied, or warped by the true ego motion",
    )
    evaluate.add_argument(
        "--task", choices=["recon", "forecast", "plan"], default="forecast", help="which table (default: forecast)"
    )
    evaluate.add_argument("--data", required=True, help="the evaluation dataset folder")
    evaluate.add_argument("--limit", type=int, help="evaluate only the first N windows")
    evaluate.add_argument(
        "--mask", choices=MASKS, default="none", help="score only the voxels inside mask_camera or mask_lidar"
    )
    _add_window(evaluate, "the forecasting windows")
    evaluate.add_argument(
        "--no-planning",
        action="store_true",
        help="score occupancy only, on every window to each scene's last frame (default: planning where every "
        "window has the frame after it, else occupancy only)",
    )
    _add_future_commands(evaluate, default="ground_truth")  # OccWorld's protocol
    evaluate.add_argument(
        "--trajectory",
        choices=["planned", "ground_truth"],
        default="planned",
        help="the ego steps a model is fed after each forecast frame: its own plan (default), or the true ones "
        "(DOME's 'GT trajectory' setting, not comparable with planned rows)",
    )
    evaluate.add_argument(
        "--occworld-windows",
        action="store_true",
        help="exactly OccWorld's traverse: T - 12 windows per scene of T frames (default: T - 11, every window "
        "whose next frame exists)",
    )
    evaluate.add_argument(
        "--planning-target",
        choices=PLANNING_TARGETS,
        default="occworld",
        help="ground-truth trajectory: OccWorld's unrotated sum of steps (default, as published) or the exact "
        "composed poses",
    )
    evaluate.add_argument(
        "--no-references", action="store_true", help="skip the copy-last and copy-warped rows under the model's"
    )
    evaluate.add_argument("--name", default="model", help="the row label")
    evaluate.add_argument(
        "--crop", action="store_true", help="crop the data to the model's grid first (as `occworlds data crop --like`)"
    )
    evaluate.add_argument("--json", help="also write the report here (and its tables as .md)")
    _add_inference_options(evaluate)
    evaluate.set_defaults(func=_cmd_eval)

    forecast = commands.add_parser("forecast", help="forecast one scene and write occupancy and the trajectory")
    forecast.add_argument("--checkpoint", required=True, help="a saved world model folder or a zoo name")
    forecast.add_argument("--scene", required=True, help="a dataset folder (its first scene) or <dataset>/gts/<scene>")
    forecast.add_argument("--out", required=True, help="folder for the forecast frames, trajectory.json and pictures")
    forecast.add_argument("--start", type=int, default=0, help="first observed frame")
    forecast.add_argument("--history", type=int, default=5, help="observed frames, the current one last (default 5)")
    forecast.add_argument("--steps", type=int, default=6, help="future frames at 2 Hz (default 6: 3 s)")
    _add_future_commands(forecast, default="hold")  # a forecast of the unknown future
    forecast.add_argument(
        "--crop", action="store_true", help="crop the scene's dataset to the model's grid first (`occworlds data crop`)"
    )
    _add_inference_options(forecast)
    forecast.set_defaults(func=_cmd_forecast)
    demo = commands.add_parser("demo", help="forecast synthetic scenes with the bundled model: a table and pictures")
    demo.add_argument("--out", default="demo", help="folder for the pictures and the generated scenes")
    demo.add_argument(
        "--model", default="cascadeocc-tiny.synthetic", help="a zoo name, a saved folder or hf-hub:org/name"
    )
    demo.add_argument("--scenes", type=int, default=3, help="synthetic scenes to generate (and to draw)")
    demo.add_argument("--frames", type=int, default=16, help="frames per synthetic scene (at least 11)")
    demo.add_argument("--scene", help="use this dataset folder (Occ3D layout) instead of synthetic scenes")
    demo.add_argument("--crop", action="store_true", help="crop --scene's frames to the model's grid first")
    demo.add_argument("--history", type=int, default=5, help="observed frames, the current one last (default 5)")
    demo.set_defaults(func=_cmd_demo)

    viz = commands.add_parser("viz", help="pictures of a labels.npz, a forecast folder or a dataset scene")
    viz.add_argument("path", help="labels.npz, the folder `occworlds forecast` wrote, or a dataset / scene folder")
    viz.add_argument(
        "--out",
        help="a folder (always), or a .png file for a labels.npz; default: PATH.png beside a labels.npz, the "
        "forecast folder itself, ./<scene>-viz for a dataset or scene",
    )
    viz.set_defaults(func=_cmd_viz)

    zoo = commands.add_parser("zoo", help="the catalogue of pretrained models").add_subparsers(
        dest="zoo_command", metavar="ZOO_COMMAND", required=True
    )
    zoo.add_parser("list", help="every entry, the grid it expects and where its weights are").set_defaults(
        func=_cmd_zoo_list
    )
    info = zoo.add_parser("info", help="all the catalogue says of one entry: source, sha256, occupancy, metrics")
    info.add_argument("name", help="a zoo name (occworlds zoo list)")
    info.set_defaults(func=_cmd_zoo_info)
    download = zoo.add_parser("download", help="fetch (pinned, sha256-checked) into the Hugging Face cache")
    download.add_argument("name", help="a zoo name (occworlds zoo list)")
    download.add_argument("--cache-dir", help="the cache folder (default: HF_HUB_CACHE)")
    download.add_argument("--force", action="store_true", help="download again even if cached")
    download.set_defaults(func=_cmd_zoo_download)

    convert = commands.add_parser("convert", help="import another codebase's checkpoint").add_subparsers(
        dest="source", metavar="SOURCE", required=True
    )
    occworld = convert.add_parser("occworld", help="OccWorld's latest.pth (world model or VAE) -> an occworlds folder")
    occworld.add_argument("checkpoint", help="the .pth file (read with torch.load(weights_only=True) only)")
    occworld.add_argument("out", help="the folder to write")
    occworld.set_defaults(func=_cmd_convert_occworld)
    return parser


def _user_message(error: BaseException) -> str | None:
    """The one line for an error the user can fix (a wrong path, config or file, an unsafe pickle, a
    full or read-only disk), whose message says what to do; None for a bug, which keeps its traceback."""
    import pickle

    from ._io import storage_advice
    from .registry import UnknownComponentError
    from .train import TrainingError

    if isinstance(error, UnknownComponentError):  # a KeyError: str() would quote its sentence
        return str(error.args[0])
    if isinstance(error, (ValueError, FileNotFoundError, FileExistsError, TrainingError, pickle.UnpicklingError)):
        return str(error)
    if isinstance(error, OSError):
        return storage_advice(error)
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``occworlds`` command line with `argv` (default: ``sys.argv[1:]``); returns the exit status."""

    parser = build_parser()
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
        return 2
    finally:
        sys.stdout = stdout


class _Printable(io.TextIOBase):
    """A text stream that writes into another with control characters escaped (:func:`printable`): a
    scene or folder named with terminal escapes shows its name, rather than clear the screen."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream

    def write(self, text: str) -> int:
        self.stream.write(printable(text))
        return len(text)

    def flush(self) -> None:
        self.stream.flush()

    def isatty(self) -> bool:
        return self.stream.isatty()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
