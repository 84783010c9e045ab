"""Occ3D-nuScenes frames on disk: ``gts/<scene>/<sample_token>/labels.npz``, read and written safely.

Each ``labels.npz`` holds ``semantics``, ``mask_lidar`` and ``mask_camera``, each ``(200, 200, 16)``
uint8 in the ego frame; classes 0..16, 17 = free. Files are read with ``allow_pickle=False``, so a
doctored file cannot run code.
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import numpy as np

from .._io import atomic_write

__all__ = ["FRAME_KEYS", "OccupancyFileError", "read_frame", "write_frame"]

FRAME_KEYS = ("semantics", "mask_lidar", "mask_camera")


class OccupancyFileError(ValueError):
    """An occupancy file that is missing, corrupt, or not in the Occ3D layout. Names the file."""


def read_frame(
    path: str | Path,
    *,
    grid_size: tuple[int, int, int] | None = (200, 200, 16),
    num_classes: int = 18,
    keys: tuple[str, ...] = FRAME_KEYS,
) -> dict[str, np.ndarray]:
    """The arrays of one ``labels.npz`` as uint8, checked: present, readable, right shape (any (X, Y, Z)
    with ``grid_size=None``), ids in range."""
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
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in keys if k not in npz.files]
            if missing:
                raise OccupancyFileError(f"{path}: lacks {missing}; an Occ3D labels.npz holds {list(FRAME_KEYS)}.")
            arrays = {k: npz[k] for k in keys}
    except OccupancyFileError:
        raise
    except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError, KeyError) as error:
        raise OccupancyFileError(f"{path}: corrupt or truncated npz ({type(error).__name__}: {error}).") from error
    for key, array in arrays.items():
        expected = tuple(grid_size) if grid_size is not None else array.shape
        if array.ndim != 3 or tuple(array.shape) != expected:
            raise OccupancyFileError(f"{path}: {key} has shape {array.shape}, expected {grid_size or '(X, Y, Z)'}.")
        if array.dtype.kind not in "uib":
            raise OccupancyFileError(f"{path}: {key} has dtype {array.dtype}, expected uint8 labels.")
    semantics = arrays.get("semantics")
    if semantics is not None and semantics.size and (semantics.min() < 0 or semantics.max() >= num_classes):
        raise OccupancyFileError(
            f"{path}: semantics holds class ids up to {int(semantics.max())}, outside [0, {num_classes - 1}]."
        )
    return {k: a.astype(np.uint8, copy=False) for k, a in arrays.items()}


def write_frame(path: str | Path, semantics: np.ndarray, mask_lidar: np.ndarray, mask_camera: np.ndarray) -> None:
    """Write one frame in the Occ3D layout (compressed npz, atomically)."""

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                semantics=semantics.astype(np.uint8),
                mask_lidar=mask_lidar.astype(np.uint8),
                mask_camera=mask_camera.astype(np.uint8),
            )

    atomic_write(Path(path), write, suffix=".npz")
