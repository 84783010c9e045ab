"""Fitting Occ3D-layout data to a model's grid: a window of every frame, centred on the ego in x and y.

A model expects its own grid (``model.occupancy``: 64 x 64 x 8 for the -tiny presets, 200 x 200 x 16
for Occ3D). :func:`crop_dataset` writes a new dataset whose frames are the central ``X x Y`` columns of
the source's, and ``Z`` layers from `z_offset` up, with their masks; a window larger than the source is
padded with free, unobserved voxels. Poses, commands and boxes are in metres in the ego frame, whose
origin the centred window keeps, so they are copied as they are. `ground_layer` chooses `z_offset` so
that the source's road (its measured ground layer) lands on the model's. `voxel_size` resamples first,
by a whole factor: coarser voxels take the most frequent occupied class of their block (free only where
the whole block is free), finer ones repeat their source voxel.

    occworlds data crop data/occ3d-mini data/occ3d-mini-64 --size 64 64 8 --ground-layer 0
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..contract import OccupancySpec
from .index import SceneIndex, SceneRecord
from .occ3d import FRAME_KEYS, read_frame, write_frame
from .stats import ground_layer as measure_ground_layer

__all__ = ["crop_dataset", "crop_frame", "crop_like", "resample_frame"]


def _window(source: int, size: int, start: int) -> tuple[slice, slice]:
    """(source slice, target slice) of a window of `size` starting at `start` (may run outside the source)."""
    lo, hi = max(start, 0), min(start + size, source)
    return slice(lo, max(hi, lo)), slice(lo - start, lo - start + max(hi - lo, 0))


def crop_frame(
    arrays: dict[str, np.ndarray], size: tuple[int, int, int], *, z_offset: int = 0, free_class: int = 17
) -> dict[str, np.ndarray]:
    """The central ``size[0] x size[1]`` columns of a frame's ``(X, Y, Z)`` arrays, layers ``z_offset``
    to ``z_offset + size[2]``; voxels outside the source are free (semantics) and unobserved (masks)."""
    X, Y, Z = arrays["semantics"].shape
    x = _window(X, size[0], (X - size[0]) // 2)
    y = _window(Y, size[1], (Y - size[1]) // 2)
    z = _window(Z, size[2], z_offset)
    out = {}
    for key, array in arrays.items():
        fill = free_class if key == "semantics" else 0
        window = np.full(size, fill, dtype=array.dtype)
        window[x[1], y[1], z[1]] = array[x[0], y[0], z[0]]
        out[key] = window
    return out


def resample_frame(
    arrays: dict[str, np.ndarray], factor: int | float, *, free_class: int = 17
) -> dict[str, np.ndarray]:
    """A frame's ``(X, Y, Z)`` arrays at voxels `factor` times larger (a whole number: blocks of factor^3
    become one voxel, the most frequent occupied class, observed if any voxel was) or smaller (1 / a
    whole number: each voxel repeated)."""
    if factor >= 1:
        k = round(factor)
        if abs(factor - k) > 1e-6 or any(n % k for n in arrays["semantics"].shape):
            raise ValueError(
                f"Resampling by {factor} needs a whole factor that divides the grid {arrays['semantics'].shape}."
            )
        out = {}
        for key, array in arrays.items():
            X, Y, Z = array.shape
            blocks = (
                array.reshape(X // k, k, Y // k, k, Z // k, k)
                .transpose(0, 2, 4, 1, 3, 5)
                .reshape(X // k, Y // k, Z // k, -1)
            )
            if key == "semantics":
                classes = max(int(array.max()) + 1, free_class + 1)
                counts = np.stack([(blocks == c).sum(-1) for c in range(classes)], -1)
                counts[..., free_class] = 0  # any occupied voxel outvotes free
                occupied = counts.sum(-1) > 0
                out[key] = np.where(occupied, counts.argmax(-1), free_class).astype(array.dtype)
            else:
                out[key] = blocks.max(-1)
        return out
    k = round(1 / factor)
    if abs(1 / factor - k) > 1e-6:
        raise ValueError(f"Resampling by {factor} needs 1 / factor to be a whole number.")
    return {key: a.repeat(k, 0).repeat(k, 1).repeat(k, 2) for key, a in arrays.items()}


def crop_dataset(
    source: SceneIndex | str | Path,
    out: str | Path,
    size: tuple[int, int, int],
    *,
    z_offset: int | None = None,
    ground_layer: int | None = None,
    voxel_size: float | None = None,
    progress: bool = True,
) -> SceneIndex:
    """Write `source`'s frames cropped to `size` (:func:`crop_frame`) and their index into `out`.

    `z_offset` is the first source layer kept; or give `ground_layer`, the layer the road should land on
    (a model's ``occupancy.ground_layer``), and the offset is measured from the source's road. Neither:
    layers from 0. `voxel_size` (metres) resamples each frame first (:func:`resample_frame`); the offsets
    and the ground layer are then in the resampled layers.
    """
    index = source if isinstance(source, SceneIndex) else SceneIndex.load(source)
    if z_offset is not None and ground_layer is not None:
        raise ValueError("Give z_offset or ground_layer, not both.")
    if len(size) != 3 or min(size) < 1:
        raise ValueError(f"size is (X, Y, Z) voxels, each >= 1; got {size}.")
    source_voxel = index.grid.get("voxel_size", 0.4)
    factor = 1.0 if voxel_size is None else voxel_size / source_voxel
    found = measure_ground_layer(index)
    if found is not None and factor != 1.0:
        found = int(found // factor) if factor > 1 else int(found * round(1 / factor))
    if ground_layer is not None:
        if found is None:
            raise ValueError(
                f"{index.root} shows no road voxels (or has no driveable_surface class), so its ground layer "
                "cannot be measured; pass z_offset instead."
            )
        z_offset = found - ground_layer
    z_offset = z_offset or 0
    out = Path(out)
    grid = index.grid
    free, voxel = grid["free_class"], source_voxel * factor
    X, Y, Z = size
    z_min = grid.get("range", [0, 0, -1.0])[2] + z_offset * voxel
    scenes = []
    work = [(scene, t) for scene in index.scenes for t in range(len(scene))]
    for scene, t in tqdm(work, desc="cropping frames", unit="frame", disable=not progress):
        arrays = read_frame(index.frame_path(scene, t), grid_size=index.grid_size, num_classes=grid["num_classes"])
        if factor != 1.0:
            arrays = resample_frame(arrays, factor, free_class=free)
        cropped = crop_frame(arrays, size, z_offset=z_offset, free_class=free)
        path = Path("gts") / scene.name / scene.frames[t]["token"] / "labels.npz"
        write_frame(out / path, *(cropped[k] for k in FRAME_KEYS))
        if t == len(scene) - 1:
            frames = [{**f, "path": str(Path("gts") / scene.name / f["token"] / "labels.npz")} for f in scene.frames]
            scenes.append(SceneRecord(scene.name, frames, scene.arrays, scene.token))
    cropped_index = SceneIndex(
        root=out,
        scenes=scenes,
        dataset=index.dataset,
        grid={
            **grid,
            "size": list(size),
            "voxel_size": voxel,
            "range": [-X * voxel / 2, -Y * voxel / 2, z_min, X * voxel / 2, Y * voxel / 2, z_min + Z * voxel],
            **({"ground_layer": found - z_offset} if found is not None and 0 <= found - z_offset < Z else {}),
        },
        frame_rate_hz=index.frame_rate_hz,
        source=f"{index.root}{f' resampled to {voxel:g} m voxels,' if factor != 1.0 else ''} cropped to "
        f"{X} x {Y} x {Z} (centred, layers {z_offset} to {z_offset + Z - 1})",
    )
    cropped_index.save(out)
    return cropped_index


def crop_like(
    source: SceneIndex | str | Path, out: str | Path, spec: OccupancySpec, *, progress: bool = True
) -> SceneIndex:
    """`source` resampled to the voxels and cropped to the grid of `spec` (a model's ``occupancy``), its
    road moved onto the spec's ground layer where both are known, else kept from layer 0."""
    index = source if isinstance(source, SceneIndex) else SceneIndex.load(source)
    movable = spec.ground_layer is not None and measure_ground_layer(index) is not None
    ground = spec.ground_layer if movable else None
    return crop_dataset(index, out, spec.grid_size, ground_layer=ground, voxel_size=spec.voxel_size, progress=progress)
