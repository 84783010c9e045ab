"""Frames on disk in the Occ3D layout: ``gts/<scene>/<sample_token>/labels.npz``, read and written safely.

Each ``labels.npz`` holds ``semantics``, ``mask_lidar`` and ``mask_camera``, each ``(X, Y, Z)`` uint8 in
the ego frame (Occ3D-nuScenes: 200 x 200 x 16; classes 0..16, 17 = free), and where the source had them
the per-voxel fields of :data:`FIELDS`: ``flow`` ``(X, Y, Z, C)`` float32, each voxel's motion in metres
per second along the grid's x, y (and z), and ``instance`` ``(X, Y, Z)`` uint16, the object each voxel
belongs to (0: none; an id names one object through its scene).
Files are read with ``allow_pickle=False``, so a doctored file cannot run code, and their labels are
checked against the dataset's label scheme (:mod:`occworlds.data.labels`), so that another source's
ids are refused rather than read as the wrong classes.
"""

from __future__ import annotations

import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import atomic_write, sha256_file
from ..errors import OccworldsError
from .labels import OCC3D_NUSCENES, LabelError, LabelScheme, check_labels

__all__ = ["FIELDS", "FRAME_KEYS", "OccupancyFileError", "load_npz", "read_frame", "write_frame"]

FRAME_KEYS = ("semantics", "mask_lidar", "mask_camera")


@dataclass(frozen=True)
class FieldSpec:
    """An optional per-voxel field a frame may carry beside its labels and masks."""

    dtype: type  # as stored and read
    vector: bool  # (X, Y, Z, C) components per voxel, else one value (X, Y, Z)
    meaning: str  # for errors: what its values are


FIELDS = {
    "flow": FieldSpec(np.float32, True, "floating-point motion"),
    "instance": FieldSpec(np.uint16, False, "integer instance ids"),
}


class OccupancyFileError(OccworldsError, ValueError):
    """An occupancy file that is missing, corrupt, or not in the Occ3D layout. Names the file."""


def load_npz(
    path: str | Path,
    keys: tuple[str, ...],
    *,
    optional: tuple[str, ...] = (),
    layout: str = "an Occ3D labels.npz",
) -> dict[str, np.ndarray]:
    """The arrays `keys` (and those of `optional` it holds) of an ``.npz``, or the one array of an
    ``.npy`` under ``keys[0]``, read without pickle; a missing, truncated or corrupt file, or a missing
    key, is an :class:`OccupancyFileError` naming the file and what `layout` holds."""
    path = Path(path)
    if not path.is_file():
        if path.is_symlink():
            raise OccupancyFileError(
                f"{path}: a symbolic link that leads to no file (broken, or a loop of links); fix it."
            )
        raise OccupancyFileError(
            f"{path}: the occupancy file is missing (the index names it, the disk does not have it)."
        )
    try:
        if path.suffix == ".npy":
            if len(keys) > 1:
                raise OccupancyFileError(
                    f"{path}: one array (.npy), where {layout} holds {list(keys)}. A sparse voxel list is "
                    "SurroundOcc's or OpenOccupancy's: occworlds data convert SOURCE OUT --from surroundocc (or "
                    "openoccupancy)."
                )
            return {keys[0]: np.load(path, allow_pickle=False)}
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in keys if k not in npz.files]
            if missing:
                raise OccupancyFileError(f"{path}: lacks {missing}; {layout} holds {list(keys)} (it has {npz.files}).")
            return {k: npz[k] for k in (*keys, *optional) if k in npz.files}
    except OccupancyFileError:
        raise
    except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError, KeyError) as error:
        kind = path.suffix.lstrip(".") or "file"
        raise OccupancyFileError(f"{path}: corrupt or truncated {kind} ({type(error).__name__}: {error}).") from error


def read_frame(
    path: str | Path,
    *,
    grid_size: tuple[int, int, int] | None = (200, 200, 16),
    labels: LabelScheme = OCC3D_NUSCENES,
    keys: tuple[str, ...] = FRAME_KEYS,
) -> dict[str, np.ndarray]:
    """The arrays of one ``labels.npz``, checked: present, readable, the right shape (any (X, Y, Z) with
    ``grid_size=None``), integer labels that fit `labels` (:func:`~occworlds.data.labels.check_labels`).
    Labels and masks come back as uint8, ``flow`` as float32."""
    path = Path(path)
    arrays = load_npz(path, keys)
    grid = tuple(grid_size) if grid_size is not None else arrays[keys[0]].shape[:3]
    for key, array in arrays.items():
        spec = FIELDS.get(key)
        vector = spec is not None and spec.vector
        if array.shape[:3] != grid or array.ndim != (4 if vector else 3):
            expected = f"{grid or '(X, Y, Z)'}{' + (components,)' if vector else ''}"
            raise OccupancyFileError(f"{path}: {key} has shape {array.shape}, expected {expected}.")
        floating = spec is not None and np.dtype(spec.dtype).kind == "f"
        if array.dtype.kind not in ("f" if floating else "uib"):
            expected = spec.meaning if spec is not None else "integer labels (uint8 in the Occ3D layout)"
            raise OccupancyFileError(f"{path}: {key} has dtype {array.dtype}, expected {expected}.")
    if "semantics" in arrays:
        try:
            check_labels(arrays["semantics"], labels, str(path))
        except LabelError as error:
            raise OccupancyFileError(str(error)) from None
    return {k: a.astype(FIELDS[k].dtype if k in FIELDS else np.uint8, copy=False) for k, a in arrays.items()}


def write_frame(
    path: str | Path,
    semantics: np.ndarray,
    mask_lidar: np.ndarray,
    mask_camera: np.ndarray,
    **fields: np.ndarray | None,
) -> str:
    """Write one frame in the Occ3D layout (compressed npz, atomically), with the :data:`FIELDS` given
    (``flow=``, ``instance=``; None leaves one out). Returns the file's sha256, which an index records so
    that ``data check`` can tell the frames it was written with from others put in their place."""
    unknown = sorted(set(fields) - set(FIELDS))
    if unknown:
        raise OccupancyFileError(f"write_frame: unknown fields {unknown}; a frame carries {sorted(FIELDS)}.")
    fields = {k: v.astype(FIELDS[k].dtype) for k, v in fields.items() if v is not None}
    digest = ""

    def write(tmp: Path) -> None:
        nonlocal digest
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                semantics=semantics.astype(np.uint8),
                mask_lidar=mask_lidar.astype(np.uint8),
                mask_camera=mask_camera.astype(np.uint8),
                **fields,
            )
        digest = sha256_file(tmp)

    atomic_write(Path(path), write, suffix=".npz")
    return digest
