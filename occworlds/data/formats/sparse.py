"""The formats that store occupied voxels as sparse lists in the lidar frame: SurroundOcc and OpenOccupancy.

Each frame is one ``.npy`` array ``(N, 4)`` of voxel indices and a label: SurroundOcc's columns are
(x, y, z, label) on 200 x 200 x 16 voxels of 0.5 m over x, y in [-50, 50] m and z in [-5, 3] m;
OpenOccupancy's (nuScenes-Occupancy) are (z, y, x, label) on 512 x 512 x 40 voxels of 0.2 m over
[-51.2, 51.2] m and [-5, 3] m. Voxels not listed are empty; label 0 in a list is noise, which both
projects ignore (255), as occworlds does (free and unobserved); 1..16 are nuScenes-lidarseg's classes.
Neither has visibility masks.

Both grids are in nuScenes' LIDAR_TOP frame (x right, y forward), centred on the lidar. The reader turns
them onto ego axes (x forward, y left: a quarter turn of the voxel array, exact) and keeps the centre;
the index then says so (``grid.origin``), and poses attached with ``poses_from`` are those of that
frame (the lidar's position, the ego's axes), so that ego motion and the reference warp stay exact.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..occ3d import OccupancyFileError, load_npz
from .base import OccupancyFormat, SourceFrame

__all__ = ["OPENOCCUPANCY", "SURROUNDOCC", "lidar_to_ego_axes"]

NOISE, IGNORE = 0, 255


def lidar_to_ego_axes(array: np.ndarray) -> np.ndarray:
    """A ``(X, Y, Z, ...)`` grid on lidar axes (x right, y forward) turned onto ego axes (x forward,
    y left): voxel ``(i, j)`` of the result is voxel ``(X - 1 - j, i)`` of the input."""
    return np.swapaxes(array[::-1], 0, 1)


def _dense(path: Path, columns: tuple[int, int, int], grid: tuple[int, int, int]) -> dict[str, np.ndarray]:
    """The dense frame of a sparse ``(N, 4)`` list whose voxel indices are in `columns` (x, y, z order)."""
    voxels = load_npz(path, ("voxels",))["voxels"]
    if voxels.ndim != 2 or voxels.shape[1] != 4 or voxels.dtype.kind not in "uif":
        raise OccupancyFileError(
            f"{path}: a sparse frame is an (N, 4) array of voxel indices and labels, got {voxels.shape} {voxels.dtype}."
        )
    if voxels.dtype.kind == "f" and (not np.isfinite(voxels).all() or (voxels != np.round(voxels)).any()):
        raise OccupancyFileError(f"{path}: voxel indices and labels must be whole numbers.")
    voxels = voxels.astype(np.int64)
    index = voxels[:, list(columns)]
    if len(voxels) and ((index < 0).any() or (index >= np.array(grid)).any()):
        low, high = index.min(0).tolist(), index.max(0).tolist()
        raise OccupancyFileError(f"{path}: voxel indices span {low}..{high}, outside the grid {grid} (x, y, z).")
    labels = voxels[:, 3]
    if len(labels) and (labels.min() < 0 or labels.max() > 16):
        raise OccupancyFileError(f"{path}: labels span {labels.min()}..{labels.max()}; expected 0 (noise) .. 16.")
    semantics = np.zeros(grid, np.int64)  # 0: empty
    semantics[index[:, 0], index[:, 1], index[:, 2]] = np.where(labels == NOISE, IGNORE, labels)
    semantics = lidar_to_ego_axes(semantics)
    ones = np.ones(semantics.shape, np.uint8)
    return {"semantics": semantics, "mask_lidar": ones, "mask_camera": ones}


SURROUNDOCC_GRID = (200, 200, 16)
OPENOCCUPANCY_GRID = (512, 512, 40)
LIDAR_FILE = re.compile(r"(?P<log>.+)__LIDAR_TOP__(?P<stamp>\d+)")
SCENE_GAP_US = 1_000_000  # key frames are 0.5 s apart: a longer gap in one log starts another scene


def _surroundocc_frames(root: Path) -> list[SourceFrame]:
    """``<lidar file>.npy`` files (their names hold the log and the lidar timestamp), in time order: a
    scene per run of one folder's frames of one log without a gap of more than a second, named after
    the folder where it holds one run (SurroundOcc's flat ``samples/`` folder holds many)."""
    paths = [root] if root.is_file() else sorted(root.rglob("*.npy"))
    runs: dict[tuple[str, str], list[SourceFrame]] = {}
    for path in paths:
        token = path.name.removesuffix(".npy").removesuffix(".bin").removesuffix(".pcd")
        named = LIDAR_FILE.fullmatch(token)
        log, stamp = (named["log"], int(named["stamp"])) if named else ("", 0)
        runs.setdefault((path.parent.name, log), []).append(SourceFrame(path.parent.name, token, path, stamp))
    scenes = []
    for frames in runs.values():
        frames.sort(key=lambda f: (f.timestamp, f.token))
        cuts = [0] + [i for i in range(1, len(frames)) if frames[i].timestamp - frames[i - 1].timestamp > SCENE_GAP_US]
        scenes += [frames[a:b] for a, b in zip(cuts, [*cuts[1:], len(frames)])]
    folders = [run[0].scene for run in scenes]
    out = []
    for run in scenes:
        log = LIDAR_FILE.fullmatch(run[0].token)
        alone = folders.count(run[0].scene) == 1 or log is None
        name = run[0].scene if alone else f"{log['log']}-{run[0].timestamp}"
        out += [SourceFrame(name, f.token, f.path, f.timestamp) for f in run]
    return out


def _openoccupancy_frames(root: Path) -> list[SourceFrame]:
    """``scene_<scene token>/occupancy/<lidar token>.npy``: a scene per folder, frames in file-name order
    (lidar tokens, not time: the order comes from ``poses_from``)."""
    paths = [root] if root.is_file() else sorted(root.rglob("*.npy"))
    frames = []
    for path in paths:
        folder = path.parent.parent if path.parent.name == "occupancy" else path.parent
        frames.append(SourceFrame(folder.name.removeprefix("scene_"), path.stem, path))
    return frames


SURROUNDOCC = OccupancyFormat(
    "surroundocc",
    "SurroundOcc",
    "surroundocc",
    "samples/<lidar file>.pcd.bin.npy, (N, 4) x, y, z, label in the lidar frame, 0.5 m",
    grid_size=SURROUNDOCC_GRID,
    voxel_size=0.5,
    point_cloud_range=(-50.0, -50.0, -5.0, 50.0, 50.0, 3.0),
    find=_surroundocc_frames,
    read=lambda path: _dense(path, (0, 1, 2), SURROUNDOCC_GRID),
    masks=(),
    lidar_centred=True,
)
OPENOCCUPANCY = OccupancyFormat(
    "openoccupancy",
    "OpenOccupancy",
    "openoccupancy",
    "scene_<scene token>/occupancy/<lidar token>.npy, (N, 4) z, y, x, label in the lidar frame, 0.2 m",
    grid_size=OPENOCCUPANCY_GRID,
    voxel_size=0.2,
    point_cloud_range=(-51.2, -51.2, -5.0, 51.2, 51.2, 3.0),
    find=_openoccupancy_frames,
    read=lambda path: _dense(path, (2, 1, 0), OPENOCCUPANCY_GRID),
    masks=(),
    lidar_centred=True,
    order_known=False,
)
