"""The formats that store dense voxel grids in ``.npz`` files: Occ3D-nuScenes, OpenOcc, Occ3D-Waymo, UniOcc.

All four hold 200 x 200 x 16 voxels of 0.4 m over x, y in [-40, 40] m and z in [-1, 5.4] m, in the
ego frame (x forward, y left); they differ in file names, keys, labels and what they carry besides.

- Occ3D-nuScenes: ``gts/<scene>/<token>/labels.npz``; ``semantics``, ``mask_lidar``, ``mask_camera``.
- OpenOcc v2: ``<scene>/<token>/labels.npz``; ``semantics`` (int32), ``flow`` (m/s along x and y) and the
  masks where a file has them.
- Occ3D-Waymo: ``<sequence>/<frame>_04.npz`` (the 0.4 m files; 10 Hz); ``voxel_label`` (free stored as
  23), ``origin_voxel_state`` (the lidar's mask), ``final_voxel_state`` and ``infov`` (the cameras').
- UniOcc: ``<scene>/<step>.npz``; ``occ_label``, ``occ_mask_camera``, ``occ_flow_forward`` (voxels per
  frame) and ``ego_to_world_transformation``.

UniOcc's ``cameras`` and ``annotations`` are pickled Python objects; they are never read (``allow_pickle``
stays off), so its agents' boxes are not in the index.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..occ3d import FRAME_KEYS, OccupancyFileError, load_npz
from .base import OccupancyFormat, SourceFrame

__all__ = ["OCC3D_NUSCENES", "OCC3D_WAYMO", "OPENOCC", "UNIOCC"]

OCC3D_GRID = dict(grid_size=(200, 200, 16), voxel_size=0.4, point_cloud_range=(-40.0, -40.0, -1.0, 40.0, 40.0, 5.4))


def _npz_frames(root: Path, pattern: str = "*.npz") -> list[SourceFrame]:
    """Frames laid out as ``<scene>/<token>/labels.npz`` or as loose ``<scene>/<token>.npz`` files (a
    scene per folder, in the order of the paths); `root` may be one file."""
    paths = [root] if root.is_file() else sorted(p for p in root.rglob(pattern) if p.name != "index.npz")
    frames = []
    for path in paths:
        nested = path.name == "labels.npz"
        scene_folder = path.parent.parent if nested else path.parent
        scene = scene_folder.name if scene_folder != root or root.is_file() else root.resolve().name
        frames.append(SourceFrame(scene, path.parent.name if nested else path.stem, path))
    return frames


def _ones(semantics: np.ndarray) -> np.ndarray:
    return np.ones(semantics.shape, np.uint8)


def _read_occ3d(path: Path) -> dict[str, np.ndarray]:
    return load_npz(path, FRAME_KEYS)


def _read_openocc(path: Path) -> dict[str, np.ndarray]:
    arrays = load_npz(
        path, ("semantics",), optional=("flow", "mask_lidar", "mask_camera"), layout="an OpenOcc labels.npz"
    )
    for key in ("mask_lidar", "mask_camera"):
        arrays.setdefault(key, _ones(arrays["semantics"]))
    return arrays


WAYMO_FREE = 23  # Occ3D-Waymo's files store free as 23; its scheme numbers it 15


def _read_waymo(path: Path) -> dict[str, np.ndarray]:
    keys = ("voxel_label", "origin_voxel_state", "final_voxel_state")
    raw = load_npz(path, keys, optional=("infov",), layout="an Occ3D-Waymo frame")
    semantics = raw["voxel_label"].astype(np.int64)
    semantics[semantics == WAYMO_FREE] = 15
    camera = raw["final_voxel_state"] != 0
    if "infov" in raw:  # the five cameras do not see all around: Occ3D scores inside their field of view
        camera &= raw["infov"] != 0
    return {
        "semantics": semantics,
        "mask_lidar": (raw["origin_voxel_state"] != 0).astype(np.uint8),
        "mask_camera": camera.astype(np.uint8),
    }


def _waymo_frames(root: Path) -> list[SourceFrame]:
    paths = [root] if root.is_file() else sorted(root.rglob("*_04.npz"))
    frames = []
    for path in paths:
        number = path.stem.split("_")[0]
        # Occ3D-Waymo's frames are 0.1 s apart: the timestamp counts them in microseconds.
        stamp = int(number) * 100_000 if number.isdigit() else 0
        frames.append(SourceFrame(path.parent.name, f"{path.parent.name}_{number}", path, stamp))
    return frames


UNIOCC_VOXEL = 0.4


def _uniocc_rate(source: Path) -> float:
    """UniOcc names its datasets by rate (``NuScenes-via-Occ3D-2Hz-val``, ``Waymo-via-Occ3D-10Hz-mini``)."""
    found = re.search(r"(\d+)Hz", str(source.resolve()))
    return float(found.group(1)) if found else 2.0


def _uniocc_frames(root: Path) -> list[SourceFrame]:
    """Time steps ``1.npz, 2.npz, ... 10.npz`` in the order of their numbers, not of their names."""
    return sorted(_npz_frames(root), key=lambda f: (f.scene, int(f.token) if f.token.isdigit() else -1, f.token))


def _read_uniocc(path: Path) -> dict[str, np.ndarray]:
    raw = load_npz(path, ("occ_label",), optional=("occ_mask_camera", "occ_flow_forward"), layout="a UniOcc frame")
    semantics = raw["occ_label"]
    arrays = {"semantics": semantics, "mask_lidar": _ones(semantics)}
    arrays["mask_camera"] = (
        (raw["occ_mask_camera"] != 0).astype(np.uint8) if "occ_mask_camera" in raw else _ones(semantics)
    )
    if "occ_flow_forward" in raw:  # voxels to the next frame -> metres per second
        arrays["flow"] = raw["occ_flow_forward"].astype(np.float32) * UNIOCC_VOXEL * _uniocc_rate(path)
    return arrays


def _uniocc_pose(path: Path) -> np.ndarray:
    pose = load_npz(path, ("ego_to_world_transformation",), layout="a UniOcc frame")["ego_to_world_transformation"]
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise OccupancyFileError(f"{path}: ego_to_world_transformation must be a finite 4 x 4 pose, got {pose.shape}.")
    return pose.astype(np.float64)


OCC3D_NUSCENES = OccupancyFormat(
    "occ3d-nuscenes",
    "Occ3D-nuScenes",
    "occ3d-nuscenes",
    "gts/<scene>/<token>/labels.npz with semantics, mask_lidar, mask_camera",
    find=_npz_frames,
    read=_read_occ3d,
    **OCC3D_GRID,
)
OPENOCC = OccupancyFormat(
    "openocc",
    "OpenOcc",
    "openocc",
    "<scene>/<token>/labels.npz with semantics (int32, 16 = free) and flow",
    find=_npz_frames,
    read=_read_openocc,
    masks=(),
    fields={"flow": {"unit": "m/s", "axes": "x forward, y left (OpenOcc's)"}},
    **OCC3D_GRID,
)
OCC3D_WAYMO = OccupancyFormat(
    "occ3d-waymo",
    "Occ3D-Waymo",
    "occ3d-waymo",
    "<sequence>/<frame>_04.npz with voxel_label, origin_voxel_state, final_voxel_state, infov (0.4 m, 10 Hz)",
    find=_waymo_frames,
    read=_read_waymo,
    frame_rate_hz=10.0,
    **OCC3D_GRID,
)
UNIOCC = OccupancyFormat(
    "uniocc",
    "UniOcc",
    "uniocc",
    "<scene>/<step>.npz with occ_label, occ_mask_camera, occ_flow_forward, ego_to_world_transformation",
    find=_uniocc_frames,
    read=_read_uniocc,
    frame_rate_hz=_uniocc_rate,
    masks=("camera",),
    fields={"flow": {"unit": "m/s", "axes": "the grid's x, y, z (UniOcc's forward flow, from voxels)"}},
    pose=_uniocc_pose,
    **OCC3D_GRID,
)
