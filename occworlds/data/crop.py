"""Fitting a dataset to a model's grid: its labels, its voxels, a window centred on the ego, its road on
the model's ground layer, and a count of whatever the window leaves out.

A model expects its own grid (``model.occupancy``: 64 x 64 x 8 voxels of 0.4 m for the -tiny presets,
Occ3D's 200 x 200 x 16 for the full ones), labels and ground layer. :func:`crop_dataset` writes a new
dataset whose frames are, in turn:

1. **relabelled** into another scheme (`labels`; :mod:`occworlds.data.labels`);
2. **resampled** to other voxels (`voxel_size`): by a whole factor, coarser voxels take the most frequent
   occupied class of their block (free only where the whole block is free) and finer ones repeat their
   source voxel; by any other factor, each voxel takes the source voxel its centre falls in;
3. **windowed**: the central ``X x Y`` columns (poses, commands and boxes are metres in the ego frame,
   whose origin the centred window keeps, so they are copied as they are) and ``Z`` layers. With
   `ground_layer` the layers follow the ground (:mod:`occworlds.data.ground`): by default each column
   starts where the ground under it lands on that layer, so a road on a slope or a ramp lies on the
   model's ground layer all along and what stands on it is kept; ``align="scene"`` shifts each scene
   rigidly instead, its road surface on that layer. Heights are then counted from the ground, as in the
   model's training data, and the new index takes the reference range (a model's, with
   :func:`crop_like`). A window larger than the source is padded with free, unobserved voxels.

Whatever lies in the window's columns but outside its layers, below the road's layer or above the top,
is counted per class and reported (``index.provenance["crop"]``); above `max_dropped` of the occupied
voxels it is a warning, or with `strict` an error.

    occworlds data crop data/occ3d-mini data/occ3d-mini-64 --like cascadeocc-tiny.synthetic
"""

from __future__ import annotations

import warnings
from collections import Counter
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm.auto import tqdm

from .._io import atomic_folder, check_output
from .._utils import check_allocation, positive_finite
from ..errors import OccworldsError
from .ground import ground_height, road_surface
from .ground import ground_layer as lowest_road_layer
from .index import SceneIndex, SceneRecord
from .labels import LabelScheme, describe_mapping, get_scheme, remap_frame, same_labels, scheme_of_grid
from .occ3d import FIELDS, write_frame

__all__ = ["MAX_DROPPED", "CropError", "crop_dataset", "crop_frame", "describe_crop", "resample_frame"]

MAX_DROPPED = 0.05  # of the occupied voxels in the window's columns, beyond which a crop warns
GROUND_FRAMES = 8  # frames per scene the road surface is measured on


class CropError(OccworldsError, ValueError):
    """A crop that cannot be made as asked, or (with strict) that would leave out too much."""


def _window(source: int, size: int, start: int) -> tuple[slice, slice]:
    """(source slice, target slice) of a window of `size` starting at `start` (may run outside the source)."""
    lo, hi = max(start, 0), min(start + size, source)
    return slice(lo, max(hi, lo)), slice(lo - start, lo - start + max(hi - lo, 0))


def _columns(shape: tuple[int, ...], size: tuple[int, int, int]) -> tuple[tuple[slice, slice], tuple[slice, slice]]:
    """The x and y windows of a centred crop of `size` from a frame of `shape`."""
    return _window(shape[0], size[0], (shape[0] - size[0]) // 2), _window(shape[1], size[1], (shape[1] - size[1]) // 2)


def crop_frame(
    arrays: dict[str, np.ndarray], size: tuple[int, int, int], *, z_offset: int = 0, free_class: int = 17
) -> dict[str, np.ndarray]:
    """The central ``size[0] x size[1]`` columns of a frame's ``(X, Y, Z, ...)`` arrays, layers ``z_offset``
    to ``z_offset + size[2]``; voxels outside the source are free (semantics), unobserved (masks) and still
    (fields)."""
    x, y = _columns(arrays["semantics"].shape, size)
    z = _window(arrays["semantics"].shape[2], size[2], z_offset)
    out = {}
    for key, array in arrays.items():
        fill = free_class if key == "semantics" else 0
        window = np.full(tuple(size) + array.shape[3:], fill, dtype=array.dtype)
        window[x[1], y[1], z[1]] = array[x[0], y[0], z[0]]
        out[key] = window
    return out


def resample_frame(
    arrays: dict[str, np.ndarray], factor: int | float, *, free_class: int = 17
) -> dict[str, np.ndarray]:
    """A frame's ``(X, Y, Z, ...)`` arrays at voxels `factor` times larger. A whole factor merges blocks of
    factor^3 voxels (the most frequent occupied class, observed if any voxel was, the mean motion of the
    voxels of that class, an instance of that class); 1 / a whole number repeats each voxel; any other
    factor takes, for each new voxel, the source voxel its centre falls in (the grid then spans the whole
    voxels that fit the source's extent)."""
    semantics = arrays["semantics"]
    k = round(factor)
    if factor >= 1 and abs(factor - k) < 1e-6:
        if any(n % k for n in semantics.shape):
            raise CropError(f"Resampling by {factor:g} needs a factor that divides the grid {semantics.shape}.")
        if k == 1:
            return dict(arrays)
        X, Y, Z = (n // k for n in semantics.shape)

        def blocks(array: np.ndarray) -> np.ndarray:  # (X, Y, Z, k^3, ...)
            split = array.reshape(X, k, Y, k, Z, k, *array.shape[3:])
            return np.moveaxis(split, (1, 3, 5), (3, 4, 5)).reshape(X, Y, Z, k**3, *array.shape[3:])

        labels = blocks(semantics)
        classes = max(int(semantics.max()) + 1, free_class + 1)
        counts = np.stack([(labels == c).sum(-1) for c in range(classes)], -1)
        counts[..., free_class] = 0  # any occupied voxel outvotes free
        occupied = counts.sum(-1) > 0
        out = {"semantics": np.where(occupied, counts.argmax(-1), free_class).astype(semantics.dtype)}
        weight = (labels == out["semantics"][..., None])[..., None]  # (X, Y, Z, k^3, 1): the winners' motion
        for key, array in arrays.items():
            if key == "semantics":
                continue
            if key == "instance":  # an object of the winning class (the highest id among its voxels)
                out[key] = np.where(weight[..., 0], blocks(array), 0).max(-1)
            elif array.ndim == 3:  # a mask: observed if any voxel was
                out[key] = blocks(array).max(-1)
            else:
                out[key] = ((blocks(array) * weight).sum(3) / np.maximum(weight.sum(3), 1)).astype(array.dtype)
        return out
    inverse = round(1 / factor)
    if abs(1 / factor - inverse) < 1e-6:
        return {key: a.repeat(inverse, 0).repeat(inverse, 1).repeat(inverse, 2) for key, a in arrays.items()}
    # Nearest source voxel of each new voxel's centre, axis by axis (the scaling is separable).
    index = [np.floor((np.arange(int(n / factor + 1e-6)) + 0.5) * factor).astype(np.int64) for n in semantics.shape]
    return {key: a[np.ix_(*index)] for key, a in arrays.items()}


def _layers(array: np.ndarray, first: np.ndarray, Z: int, fill: float) -> np.ndarray:
    """``Z`` layers of each column of a ``(X, Y, Z_source, ...)`` array, from ``first`` ``(X, Y)`` on; layers
    outside the source are `fill`."""
    index = first[..., None] + np.arange(Z)  # (X, Y, Z) source layers
    inside = (index >= 0) & (index < array.shape[2])
    index = np.clip(index, 0, array.shape[2] - 1)
    extra = (1,) * (array.ndim - 3)  # the components of a field
    taken = np.take_along_axis(array, index.reshape(*index.shape, *extra), 2)
    return np.where(inside.reshape(*inside.shape, *extra), taken, np.array(fill, array.dtype))


def _metres(value: float) -> float:
    """A coordinate rounded to the micrometre: -0.2, not -0.19999999999999996."""
    return round(float(value), 6) + 0.0


class _Frames:
    """The frames of a source index as the crop sees them: relabelled, then resampled."""

    def __init__(self, index: SceneIndex, target: LabelScheme, factor: float) -> None:
        self.index, self.source, self.target, self.factor = index, index.labels, target, factor
        self.relabel = not same_labels(self.source, target)
        self.ignored = np.zeros(self.source.num_classes, np.int64)  # voxels of each source class the labels drop

    def read(self, scene: SceneRecord, t: int, *, count: bool = True) -> dict[str, np.ndarray]:
        arrays = self.index.read_frame(scene, t, fields=True)
        if self.relabel:
            arrays, ignored = remap_frame(arrays, self.source, self.target)
            if count:
                self.ignored += ignored
        return resample_frame(arrays, self.factor, free_class=self.target.free) if self.factor != 1.0 else arrays


def _scene_offsets(
    frames: _Frames, size: tuple[int, int, int], ground_layer: int, progress: bool
) -> tuple[list[int], list[int | None]]:
    """Per scene, the first source layer that puts its road surface on `ground_layer`, and the surface's
    layer (None for a scene without road, which takes the most common offset of the others)."""
    road = frames.target.road_id
    surfaces: list[int | None] = []
    scenes = frames.index.scenes
    for scene in tqdm(scenes, desc="measuring the road", unit="scene", disable=not progress or len(scenes) < 2):
        picks = np.linspace(0, len(scene) - 1, min(len(scene), GROUND_FRAMES)).round().astype(int)
        columns = []
        for t in sorted(set(picks.tolist())):
            semantics = frames.read(scene, t, count=False)["semantics"]
            x, y = _columns(semantics.shape, size)
            columns.append(road_surface(semantics[x[0], y[0]], road))
        surfaces.append(lowest_road_layer(columns))
    measured = [g - ground_layer for g in surfaces if g is not None]
    if not measured:
        raise CropError(
            f"{frames.index.root} shows no {frames.target.road} in the window's columns, so its ground layer "
            "cannot be measured; give the first layer to keep instead (--z-offset)."
        )
    fallback = Counter(measured).most_common(1)[0][0]
    return [fallback if g is None else g - ground_layer for g in surfaces], surfaces


def _report(
    below: np.ndarray, kept: np.ndarray, above: np.ndarray, frames: _Frames, max_dropped: float
) -> dict[str, Any]:
    """What the window left out, per class and in all (fractions of the occupied voxels in its columns),
    and the voxels the relabelling dropped."""
    target, free = frames.target, frames.target.free
    occupied = [c for c in range(target.num_classes) if c != free]
    total = (kept + below + above)[occupied]

    def share(part: np.ndarray) -> float:
        return float(part[occupied].sum() / max(total.sum(), 1))

    per_class = {
        target.class_names[c]: round(float((below[c] + above[c]) / n), 4)
        for c, n in zip(occupied, total)
        if n and below[c] + above[c]
    }
    report: dict[str, Any] = {
        "dropped": round(share(below) + share(above), 4),
        "below": round(share(below), 4),
        "above": round(share(above), 4),
        "classes": dict(sorted(per_class.items(), key=lambda kv: -kv[1])),
        "max_dropped": max_dropped,
    }
    if frames.relabel:
        report["labels"] = {
            "from": frames.source.name,
            "to": target.name,
            "mapping": describe_mapping(frames.source, target),
            "ignored": {frames.source.class_names[c]: int(n) for c, n in enumerate(frames.ignored) if n},
        }
    return report


def describe_crop(report: dict[str, Any]) -> list[str]:
    """The crop report of :func:`crop_dataset` in sentences, for the command line."""
    lines = []
    if "labels" in report:
        labels = report["labels"]
        ignored = ", ".join(f"{name} {n}" for name, n in labels["ignored"].items()) or "none"
        lines.append(
            f"labels {labels['from']} -> {labels['to']}: {'; '.join(labels['mapping'])} (voxels ignored: {ignored})"
        )
    classes = ", ".join(f"{name} {100 * f:.1f} %" for name, f in list(report["classes"].items())[:6])
    lines.append(
        f"left out {100 * report['dropped']:.1f} % of the occupied voxels in the window's columns "
        f"({100 * report['below']:.1f} % below its layers, {100 * report['above']:.1f} % above)"
        + (f"; by class: {classes}" if classes else "")
    )
    return lines


def _tally(semantics: np.ndarray, first: np.ndarray, Z: int, K: int) -> np.ndarray:
    """``(3, K)`` the voxels of each class below, inside and above the `Z` layers from `first` of each column."""
    layer = np.arange(semantics.shape[2])
    start = first[..., None]  # (X, Y, 1)
    parts = (layer < start, (layer >= start) & (layer < start + Z), layer >= start + Z)
    return np.stack([np.bincount(semantics[part], minlength=K)[:K] for part in parts])


def _left_out_too_much(report: dict[str, Any], root: Path, height: float, Z: int, strict: bool) -> None:
    """Warn, or with `strict` raise, that a crop left out more than its ``max_dropped``."""
    parts = [f"{100 * report['above']:.1f} % lie above its {Z} layers ({height:g} m)"] if report["above"] else []
    if report["below"]:
        parts.append(f"{100 * report['below']:.1f} % lie below its lowest layer")
    message = (
        f"The crop of {root} leaves out {100 * report['dropped']:.1f} % of the occupied voxels in the window's "
        f"columns, more than {100 * report['max_dropped']:g} % (max_dropped): {' and '.join(parts)}"
    )
    if strict:
        raise CropError(f"{message}. Choose other layers (--z-offset), a taller grid, or drop --strict.")
    warnings.warn(message + ".", stacklevel=3)


class _Window:
    """Writes the frames of a crop, scene by scene, and counts what its layers leave out."""

    def __init__(
        self,
        frames: _Frames,
        size: tuple[int, int, int],
        ground_layer: int | None,
        by_column: bool,
        offsets: list[int],
        surfaces: list[int | None],
    ) -> None:
        self.frames, self.size, self.ground_layer = frames, size, ground_layer
        self.column_ground = ground_layer if by_column else None  # the layer each column's ground lands on
        self.offsets, self.surfaces = offsets, surfaces
        self.tally = np.zeros((3, frames.target.num_classes), np.int64)  # (below, kept, above) voxels per class

    def _first_layers(self, s: int, t: int, semantics: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
        """``(X, Y)`` the first source layer of each column: the ground under it on the ground layer (a frame
        without ground keeps the `previous` frame's), or the scene's one offset."""
        if self.column_ground is None:
            return np.full(self.size[:2], self.offsets[s])
        height = ground_height(semantics, self.frames.target.ground_ids)
        first = previous if height is None else height - self.column_ground
        if first is None:
            path = self.frames.index.frame_path(self.frames.index.scenes[s], t)
            raise CropError(
                f"{path} shows no ground in the window's columns to align on: crop with align='scene' "
                "(--align scene) or give the first layer to keep (--z-offset)."
            )
        return first

    def write(self, s: int, folder: Path, progress: bool) -> SceneRecord:
        """Scene `s` cropped into `folder`: its frames written (their sha256 recorded), its record returned."""
        scene, (X, Y, Z), free = self.frames.index.scenes[s], self.size, self.frames.target.free
        records, shifts = [], []
        for t in tqdm(range(len(scene)), desc=f"cropping {scene.name}", unit="frame", disable=not progress):
            arrays = self.frames.read(scene, t)
            columns = crop_frame(arrays, (X, Y, arrays["semantics"].shape[2]), free_class=free)  # every layer
            first = self._first_layers(s, t, columns["semantics"], shifts[-1] if shifts else None)
            shifts.append(first)
            self.tally += _tally(columns["semantics"], first, Z, self.frames.target.num_classes)
            cropped = {k: _layers(a, first, Z, free if k == "semantics" else 0) for k, a in columns.items()}
            path = Path("gts") / scene.name / scene.frames[t]["token"] / "labels.npz"
            keys = ("semantics", "mask_lidar", "mask_camera")
            fields = {k: cropped.get(k) for k in FIELDS}
            digest = write_frame(folder / path, *(cropped[k] for k in keys), **fields)
            records.append({**scene.frames[t], "path": str(path), "sha256": digest})
        layers = np.stack(shifts)
        crop = {"z_offset": int(np.median(layers))}
        if self.column_ground is not None:
            crop["z_offset_range"] = [int(layers.min()), int(layers.max())]
        if self.surfaces[s] is not None:
            crop["road_layer"] = self.surfaces[s]
        return SceneRecord(scene.name, records, scene.arrays, scene.token, {**scene.info, "crop": crop})

    def describe(self, scenes: list[SceneRecord]) -> str:
        """How the layers were chosen, for the index's ``source``."""
        Z = self.size[2]
        if self.column_ground is not None:
            spans = [sc.info["crop"]["z_offset_range"] for sc in scenes]
            return (
                f"the ground under each column on layer {self.column_ground}: columns shifted by "
                f"{min(a for a, _ in spans)} to {max(b for _, b in spans)} layers"
            )
        layers = Counter(f"{o}..{o + Z - 1}" for o in self.offsets)
        spans = ", ".join(f"{span} ({n} scene{'s' * (n > 1)})" for span, n in layers.most_common())
        if self.ground_layer is None:
            return f"layers {spans}"
        return f"the road on layer {self.ground_layer}: source layers {spans}"


def crop_dataset(
    source: SceneIndex | str | Path,
    out: str | Path,
    size: tuple[int, int, int],
    *,
    z_offset: int | None = None,
    ground_layer: int | None = None,
    voxel_size: float | None = None,
    labels: str | LabelScheme | None = None,
    align: Literal["column", "scene"] = "column",
    reference_range: tuple[float, ...] | None = None,
    max_dropped: float = MAX_DROPPED,
    strict: bool = False,
    overwrite: bool = False,
    progress: bool = True,
) -> SceneIndex:
    """Write `source`'s frames relabelled to `labels`, resampled to `voxel_size` (metres) and cropped to
    `size` (see the module docstring), with their index, into `out`.

    `z_offset` is the first source layer kept (default 0); or give `ground_layer`, the layer the ground
    should land on (a model's ``occupancy.ground_layer``): with ``align="column"`` each column is shifted by
    the ground under it (:func:`~occworlds.data.ground.ground_height`), with ``"scene"`` each scene rigidly
    by its road surface (:func:`~occworlds.data.ground.ground_layer`); the offsets and the ground layer
    count resampled layers. An aligned crop takes the z of
    `reference_range` (``(x0, y0, z0, x1, y1, z1)``, a model's ``point_cloud_range``; default: the
    source's lowest z) for its lowest layer. Above `max_dropped` of the occupied voxels left out, it
    warns, or with `strict` raises a :class:`CropError` before writing the index. `out` must not be, hold
    or lie inside the source, and is replaced whole where it exists only with `overwrite`: the crop is
    written beside it and renamed into place.
    """
    index = source if isinstance(source, SceneIndex) else SceneIndex.load(source)
    out = Path(out)
    if z_offset is not None and ground_layer is not None:
        raise CropError("Give z_offset or ground_layer, not both.")
    if align not in ("column", "scene"):
        raise CropError(f"align is 'column' (the ground under each column) or 'scene' (one shift), got {align!r}.")
    if len(size) != 3 or min(size) < 1:
        raise CropError(f"size is (X, Y, Z) voxels, each >= 1; got {size}.")
    source_voxel = index.grid.get("voxel_size", 0.4)
    factor = 1.0 if voxel_size is None else positive_finite(voxel_size, "voxel_size") / source_voxel
    voxel = source_voxel * factor
    resampled = [n / factor for n in index.grid_size]
    # Per voxel of a window's columns: the frame's arrays, the layer indices (int64) and the masks of the tally.
    X, Y, Z = size
    check_allocation(X * Y * max(Z, resampled[2]) + np.prod(resampled), 40, f"A crop to {X} x {Y} x {Z} voxels")
    check_output(out, [index.root], overwrite=overwrite)
    target = scheme_of_grid(index.grid) if labels is None else get_scheme(labels)
    frames = _Frames(index, target, factor)
    by_column = ground_layer is not None and align == "column"
    if by_column:  # measured frame by frame below
        offsets, surfaces = [0] * len(index.scenes), [None] * len(index.scenes)
    elif ground_layer is not None:
        offsets, surfaces = _scene_offsets(frames, size, ground_layer, progress)
    else:
        offsets, surfaces = [z_offset or 0] * len(index.scenes), [None] * len(index.scenes)
    with atomic_folder(out) as tmp:  # a crop killed half-way leaves the old dataset (or none), never a mix
        window = _Window(frames, size, ground_layer, by_column, offsets, surfaces)
        scenes = [window.write(s, tmp, progress) for s in range(len(index.scenes))]
        report = _report(*window.tally, frames, max_dropped)
        if report["dropped"] > max_dropped:
            _left_out_too_much(report, index.root, Z * voxel, Z, strict)
        if reference_range is not None:
            x0, y0, z0 = reference_range[:3]
        else:
            low = index.grid.get("range", [0.0, 0.0, -1.0])[2]
            x0, y0, z0 = -X * voxel / 2, -Y * voxel / 2, low + (0 if ground_layer is not None else offsets[0] * voxel)
        grid = {
            **{k: v for k, v in index.grid.items() if k != "ground_layer"},
            **target.grid_entry(),
            "size": list(size),
            "voxel_size": _metres(voxel),
            "range": [_metres(v) for v in (x0, y0, z0, x0 + X * voxel, y0 + Y * voxel, z0 + Z * voxel)],
            **({"ground_layer": ground_layer} if ground_layer is not None else {}),
        }
        resampling = f" resampled to {voxel:g} m voxels," if factor != 1.0 else ""
        cropped_index = SceneIndex(
            root=out,
            scenes=scenes,
            dataset=index.dataset,
            grid=grid,
            frame_rate_hz=index.frame_rate_hz,
            source=f"{index.root}{resampling} cropped to {X} x {Y} x {Z} (centred; {window.describe(scenes)})",
            poses=index.poses,
            provenance={**index.provenance, "crop": report},
        )
        cropped_index.save(tmp)
    return cropped_index
