"""Fitting Occ3D-layout data to a model's grid: a window of every frame, centred on the ego in x and y.

A model expects its own grid (``model.occupancy``: 64 x 64 x 8 for the -tiny presets, 200 x 200 x 16
for Occ3D). :func:`crop_dataset` writes a new dataset whose frames are the central ``X x Y`` columns of
the source's, and ``Z`` layers from `z_offset` up, with their masks; a window larger than the source is
padded with free, unobserved voxels. Poses, commands and boxes are in metres in the ego frame, whose
origin the centred window keeps, so they are copied as they are. `ground_layer` chooses `z_offset` so
that the source's road (its measured ground layer) lands on the model's.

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

__all__ = ["crop_dataset", "crop_frame", "crop_like"]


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


def crop_dataset(
    source: SceneIndex | str | Path,
    out: str | Path,
    size: tuple[int, int, int],
    *,
    z_offset: int | None = None,
    ground_layer: int | None = None,
    progress: bool = True,
) -> SceneIndex:
    """Write `source`'s frames cropped to `size` (:func:`crop_frame`) and their index into `out`.

    `z_offset` is the first source layer kept; or give `ground_layer`, the layer the road should land on
    (a model's ``occupancy.ground_layer``), and the offset is measured from the source's road. Neither:
    layers from 0.
    """
    index = source if isinstance(source, SceneIndex) else SceneIndex.load(source)
    if z_offset is not None and ground_layer is not None:
        raise ValueError("Give z_offset or ground_layer, not both.")
    if len(size) != 3 or min(size) < 1:
        raise ValueError(f"size is (X, Y, Z) voxels, each >= 1; got {size}.")
    found = measure_ground_layer(index)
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
    free, voxel = grid["free_class"], grid.get("voxel_size", 0.4)
    X, Y, Z = size
    z_min = grid.get("range", [0, 0, -1.0])[2] + z_offset * voxel
    scenes = []
    work = [(scene, t) for scene in index.scenes for t in range(len(scene))]
    for scene, t in tqdm(work, desc="cropping frames", unit="frame", disable=not progress):
        arrays = read_frame(index.frame_path(scene, t), grid_size=index.grid_size, num_classes=grid["num_classes"])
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
            "range": [-X * voxel / 2, -Y * voxel / 2, z_min, X * voxel / 2, Y * voxel / 2, z_min + Z * voxel],
            **({"ground_layer": found - z_offset} if found is not None and 0 <= found - z_offset < Z else {}),
        },
        frame_rate_hz=index.frame_rate_hz,
        source=f"{index.root} cropped to {X} x {Y} x {Z} (centred, layers {z_offset} to {z_offset + Z - 1})",
    )
    cropped_index.save(out)
    return cropped_index


def crop_like(
    source: SceneIndex | str | Path, out: str | Path, spec: OccupancySpec, *, progress: bool = True
) -> SceneIndex:
    """`source` cropped to the grid of `spec` (a model's ``occupancy``), its road moved onto the spec's
    ground layer where both are known, else kept from layer 0."""
    index = source if isinstance(source, SceneIndex) else SceneIndex.load(source)
    movable = spec.ground_layer is not None and measure_ground_layer(index) is not None
    ground = spec.ground_layer if movable else None
    return crop_dataset(index, out, spec.grid_size, ground_layer=ground, progress=progress)
