"""A dataset fitted to a model: its labels, voxels, grid and range, each scene's road on the model's
ground layer (``occworlds data crop --like``), kept or in a temporary folder for one command."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path
from typing import Any

from .._io import sweep_stale, temporary_name
from ..contract import OccupancySpec
from .crop import crop_dataset
from .index import SceneIndex, locate_scene
from .labels import scheme_of_spec

__all__ = ["FITTED_PREFIX", "crop_like", "fitted_copy"]

FITTED_PREFIX = "occworlds-crop-"  # the temporary datasets of fitted_copy, named with their process id


def crop_like(source: SceneIndex | str | Path, out: str | Path, spec: OccupancySpec, **options: Any) -> SceneIndex:
    """`source` in the labels, voxels, grid and range of `spec` (a model's ``occupancy``), each scene's road
    moved onto the spec's ground layer where the spec records one (:func:`crop_dataset` `options`)."""
    return crop_dataset(
        source,
        out,
        spec.grid_size,
        ground_layer=spec.ground_layer,
        voxel_size=spec.voxel_size,
        labels=scheme_of_spec(spec),
        reference_range=spec.point_cloud_range if spec.ground_layer is not None else None,
        **options,
    )


def fitted_copy(path: str | Path, spec: OccupancySpec) -> tuple[Path, SceneIndex]:
    """`path` (a dataset, or one scene folder of one) fitted to `spec` in a temporary folder that is
    removed when the process exits; the path to read (the dataset, or that scene in it) and its index.
    What a killed process left is swept first (its process id is gone)."""
    index, scene = locate_scene(path)
    temp = Path(tempfile.gettempdir())
    sweep_stale(temp, FITTED_PREFIX)
    out = temp / temporary_name(FITTED_PREFIX)
    atexit.register(shutil.rmtree, out, ignore_errors=True)
    fitted = crop_like(index, out, spec, progress=False)
    return (out if (Path(path) / "index.json").is_file() else out / "gts" / index.scenes[scene].name), fitted
