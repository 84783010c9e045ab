"""``occworlds data check``: what a dataset or a frame holds, what is wrong with it, and the one command
that fits it to a model.

:func:`check_dataset` reads every frame an index names, against its grid and label scheme, and reports
the unreadable ones (missing files grouped, with the first few named), the grid rounded to its voxels,
the labels, frames that are not those the index was written with (their sha256, where the index
records it), the road's layer per scene (:mod:`occworlds.data.ground`), how the dataset was made
(``provenance``: a conversion's source and mapping, a crop's layers and what it left out), scenes too
short to forecast, and, given a model's occupancy, every difference with the command that removes them.
:func:`check_frame` does the same for a single file of any known format.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from .._io import sha256_file
from .._utils import shell_command
from ..contract import OccupancySpec
from .crop import describe_crop
from .formats import OCC3D_NUSCENES, read_source_frame
from .ground import ground_layer, road_surface
from .index import SceneIndex, SceneRecord
from .labels import LabelScheme, check_labels, get_scheme
from .occ3d import OccupancyFileError

__all__ = ["check_dataset", "check_frame", "describe_grid"]

SHOWN = 3  # unreadable frames named one by one; the rest are counted


def describe_grid(grid_size: tuple[int, ...], voxel: float, ranges: tuple[float, ...]) -> str:
    """``64 x 64 x 8 voxels of 0.4 m over x -12.8..12.8, y -12.8..12.8, z -1..2.2 m``, rounded to the voxel."""
    digits = max(0, -int(np.floor(np.log10(voxel))) + 1) if voxel > 0 else 3

    def span(lo: float, hi: float) -> str:
        return f"{round(lo, digits):g}..{round(hi, digits):g}"

    axes = ", ".join(f"{a} {span(ranges[i], ranges[i + 3])}" for i, a in enumerate("xyz"))
    return f"{' x '.join(map(str, grid_size))} voxels of {voxel:g} m over {axes} m"


def _classes(semantics: np.ndarray, scheme: LabelScheme) -> str:
    counts = np.bincount(semantics.reshape(-1).astype(np.int64), minlength=scheme.num_classes)
    return ", ".join(
        f"{scheme.class_names[c]} {100 * n / semantics.size:.2f} %"
        for c, n in enumerate(counts[: scheme.num_classes])
        if n
    )


def _road(surfaces: list[np.ndarray]) -> str:
    layer = ground_layer(surfaces)
    if layer is None:
        return "no road voxels"
    layers = np.concatenate([s[s >= 0] for s in surfaces])
    spread = np.bincount(layers)
    shares = ", ".join(f"{z}: {100 * n / layers.size:.0f} %" for z, n in enumerate(spread) if n)
    return (
        f"road surface at layer {layer} (the lowest layer holding the surface of 5 % or more of its columns; "
        f"by layer: {shares})"
    )


def check_frame(path: str | Path, labels: str | None = None) -> list[str]:
    """What one frame file holds, read as its detected format (or checked against the scheme `labels`,
    which raises naming both where they disagree), and how to bring it in."""
    path = Path(path)
    arrays, fmt, scheme = read_source_frame(path)
    semantics = arrays["semantics"]
    scheme = scheme if labels is None else get_scheme(labels)
    check_labels(semantics, scheme, str(path))
    fields = [k for k in arrays if k not in ("semantics", "mask_lidar", "mask_camera")]
    lines = [
        f"{path}: a valid {fmt.title} frame, {' x '.join(map(str, semantics.shape))} voxels of {fmt.voxel_size:g} m, "
        f"labels {scheme.describe()}" + (f", with {', '.join(fields)}" if fields else ""),
        _road([road_surface(semantics, scheme.road_id)]),
        f"classes: {_classes(semantics, scheme)}",
    ]
    folder = path.parent.parent if path.name == "labels.npz" else path.parent
    if fmt is OCC3D_NUSCENES:
        command = shell_command("occworlds", "data", "index-frames", folder, "--out", "DATASET")
        lines.append(f"to index it (and its folder's other frames): {command}")
    else:
        lines.append(
            f"to bring it in: {shell_command('occworlds', 'data', 'convert', path, 'DATASET', '--from', fmt.name)}"
        )
    return lines


def _read_every_frame(
    index: SceneIndex, frames: list[tuple[SceneRecord, int]], progress: bool
) -> tuple[list[Path], list[str], dict[str, list[Any]]]:
    """Read `frames` as training would: the missing files, the problems of the unreadable ones, and each
    scene's road surfaces (for its ground layer)."""
    scheme = index.labels
    missing, problems, surfaces = [], [], {}
    for scene, t in tqdm(frames, desc="checking frames", unit="frame", disable=not progress):
        path = index.frame_path(scene, t)
        if not path.is_file() and not path.is_symlink():
            missing.append(path)
            continue
        recorded = scene.frames[t].get("sha256")
        if recorded and sha256_file(path) != recorded:  # the index was written with another file there
            problems.append(
                f"{path} is not the frame this index was written with (its sha256 differs): the dataset was changed "
                "or mixed with another since; write it again."
            )
            continue
        try:
            semantics = index.read_frame(scene, t)["semantics"]
        except OccupancyFileError as error:
            problems.append(str(error))
            continue
        surfaces.setdefault(scene.name, []).append(road_surface(semantics, scheme.road_id))
    return missing, problems, surfaces


def check_dataset(
    index: SceneIndex,
    *,
    expected: OccupancySpec | None = None,
    model: str | None = None,
    window: int = 11,
    progress: bool = True,
) -> tuple[list[str], bool]:
    """The report of a dataset (see the module docstring) and whether every frame could be read.
    `expected` is a model's occupancy (`model` its name, for the advice); `window` the frames a
    forecasting window shows (5 observed + 6 forecast)."""
    scheme = index.labels
    frames = [(s, t) for s in index.scenes for t in range(len(s))]
    missing, problems, surfaces = _read_every_frame(index, frames, progress)
    lines = list(problems[:SHOWN])
    if len(problems) > SHOWN:
        lines.append(f"... and {len(problems) - SHOWN} more unreadable frames")
    if missing:
        shown = ", ".join(str(p) for p in missing[:SHOWN])
        where = index.root / "gts" if all(str(p).startswith(str(index.root / "gts")) for p in missing) else "elsewhere"
        more = " ..." if len(missing) > SHOWN else ""
        lines.append(
            f"{len(missing)} of {len(frames)} frames are missing, e.g. {shown}{more}: the index expects them under "
            f"{where}; link the occupancy there ({shell_command('ln', '-s', '/path/to/gts', index.root / 'gts')})"
        )
    bad = len(missing) + len(problems)
    lines.append(f"{len(index.scenes)} scenes, {len(frames)} frames, {bad} unreadable")
    all_surfaces = [s for scene in surfaces.values() for s in scene]
    spec = OccupancySpec.from_grid(index.grid)  # its ground measured on the frames just read
    if spec.ground_layer is None:
        spec = replace(spec, ground_layer=ground_layer(all_surfaces))
    lines.append(f"grid {describe_grid(spec.grid_size, spec.voxel_size, spec.point_cloud_range)}")
    lines.append(
        f"labels {scheme.describe()}"
        + (f"; masks: {', '.join(index.grid['masks']) or 'none'}" if "masks" in index.grid else "")
        + (f"; fields: {', '.join(index.fields)}" if index.fields else "")
        + ("" if index.poses else "; no ego poses (reconstruction and pictures only)")
    )
    per_scene = Counter(ground_layer(s) for s in surfaces.values())
    road = _road(all_surfaces)
    if len(per_scene) > 1:
        road += "; per scene: " + ", ".join(f"layer {g} in {n}" for g, n in sorted(per_scene.items(), key=str))
    lines.append(road)
    convert = index.provenance.get("convert")
    if convert:
        mapping = "; labels " + "; ".join(convert["labels"]) if convert.get("labels") else ""
        lines.append(f"converted from {convert['from']} at {convert['path']} (poses: {convert['poses']}){mapping}")
    if "crop" in index.provenance:
        lines += [f"cropped: {line}" for line in describe_crop(index.provenance["crop"])]
    if expected is not None:
        lines += _fit(index, spec, expected, model or "the model")
    short = [f"{s.name} ({len(s)} frames)" for s in index.scenes if len(s) < window + 1]
    if short:
        lines.append(
            f"warning: {len(short)} scene(s) have fewer than {window + 1} frames, too short for a forecasting window "
            f"of {window} frames and the frame after it that planning needs: {', '.join(short[:10])}"
            f"{' ...' if len(short) > 10 else ''}. eval leaves them out where other scenes can be planned on, else "
            f"scores the occupancy of those of {window} frames or more; --history N observes fewer."
        )
    return lines, bad == 0


def _fit(index: SceneIndex, data: OccupancySpec, expected: OccupancySpec, model: str) -> list[str]:
    """What keeps the data from fitting the model, and the one command that removes all of it."""
    differences = [what for what, _ in expected.mismatches(data)]
    if expected.ground_shift(data):
        differences.append(f"the road at layer {data.ground_layer} instead of {expected.ground_layer}")
    if not differences:
        return [f"fits {model}"]
    fix = shell_command("occworlds", "data", "crop", index.root, f"{index.root}-fit", "--like", model)
    return [f"warning: against {model}: {what}" for what in differences] + [
        f"to fit it (labels, voxels, grid and road layer at once): {fix}"
    ]
