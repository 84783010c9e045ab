"""Readers of the public occupancy formats: each turns a folder of its files into the library's index.

=================  =============================================  ======  =========================
format             files                                          labels  poses in the files
=================  =============================================  ======  =========================
occ3d-nuscenes     ``gts/<scene>/<token>/labels.npz``             17 free no (``data convert-infos``)
openocc            ``<scene>/<token>/labels.npz``, with flow      16 free no
occ3d-waymo        ``<sequence>/<frame>_04.npz``, 10 Hz           15 free no
uniocc             ``<scene>/<step>.npz``, with flow              10 free yes
surroundocc        ``samples/<lidar file>.npy``, sparse, lidar    0 free  no
openoccupancy      ``scene_*/occupancy/<lidar token>.npy``        0 free  no
=================  =============================================  ======  =========================

    occworlds data convert /data/openocc_v2 data/openocc --from openocc [--labels occ3d-nuscenes]

:func:`detect_format` tells a format from one of its files, :func:`read_source_frame` reads any single
frame in the library's layout (for ``data check`` and ``viz`` of a loose file), and
:func:`convert_dataset` converts a folder, its format given or detected.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import InputError
from ..index import SceneIndex
from ..labels import LabelScheme, detect_schemes
from ..occ3d import OccupancyFileError
from .base import OccupancyFormat, SourceFrame, convert_format
from .dense import OCC3D_NUSCENES, OCC3D_WAYMO, OPENOCC, UNIOCC
from .sparse import OPENOCCUPANCY, SURROUNDOCC, lidar_to_ego_axes

__all__ = [
    "FORMATS",
    "OccupancyFormat",
    "SourceFrame",
    "convert_dataset",
    "convert_format",
    "detect_format",
    "lidar_to_ego_axes",
    "read_source_frame",
]

FORMATS: dict[str, OccupancyFormat] = {
    f.name: f for f in (OCC3D_NUSCENES, OPENOCC, OCC3D_WAYMO, UNIOCC, SURROUNDOCC, OPENOCCUPANCY)
}


def _first_file(path: Path) -> Path:
    if path.is_file():
        return path
    for pattern in ("*.npz", "*.npy"):
        found = next((p for p in sorted(path.rglob(pattern)) if p.name != "index.npz"), None)
        if found is not None:
            return found
    raise OccupancyFileError(f"{path} holds no .npz or .npy occupancy files.")


def detect_format(path: str | Path) -> OccupancyFormat:
    """The format of a frame file, or of the first one in a folder: by its keys (``voxel_label`` is
    Occ3D-Waymo's, ``occ_label`` UniOcc's, ``semantics`` Occ3D's or OpenOcc's by the label scheme it
    fits), or for a sparse ``.npy`` list by where it lies (``occupancy/`` is OpenOccupancy's) and the
    extent of its indices."""
    file = _first_file(Path(path))
    if file.suffix == ".npy":
        voxels = np.load(file, mmap_mode="r", allow_pickle=False)
        if file.parent.name == "occupancy" or (voxels.ndim == 2 and len(voxels) and voxels[:, :3].max() >= 200):
            return OPENOCCUPANCY
        return SURROUNDOCC
    with np.load(file, allow_pickle=False) as npz:
        keys = set(npz.files)
        if "voxel_label" in keys:
            return OCC3D_WAYMO
        if "occ_label" in keys:
            return UNIOCC
        if "semantics" not in keys:
            raise OccupancyFileError(f"{file}: no known occupancy format has the keys {sorted(keys)}.")
        schemes = [s.name for s in detect_schemes(npz["semantics"])]
    if "openocc" in schemes:
        return OPENOCC
    if "occ3d-nuscenes" in schemes:
        return OCC3D_NUSCENES
    raise OccupancyFileError(
        f"{file}: its semantics fit no known label scheme's free id; convert it naming its format (--from)."
    )


def read_source_frame(path: str | Path) -> tuple[dict[str, np.ndarray], OccupancyFormat, LabelScheme]:
    """One frame of any known format in the library's layout (its own labels, masks, fields), with the
    format and scheme it was read as."""
    fmt = detect_format(path)
    return fmt.read(Path(path)), fmt, fmt.scheme


def convert_dataset(
    source: str | Path, out: str | Path, *, fmt: str | OccupancyFormat | None = None, **options: object
) -> SceneIndex:
    """:func:`~occworlds.data.formats.base.convert_format` with the format named (one of :data:`FORMATS`)
    or detected from the first file under `source`."""
    if fmt is None:
        fmt = detect_format(source)
    elif not isinstance(fmt, OccupancyFormat):
        if fmt not in FORMATS:
            raise InputError(f"Unknown occupancy format {fmt!r}; the known ones are {', '.join(FORMATS)}.")
        fmt = FORMATS[fmt]
    return convert_format(fmt, source, out, **options)
