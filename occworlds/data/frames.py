"""Indexing a folder of bare Occ3D frames, without the ego poses a converter would bring.

``occworlds data index-frames FOLDER`` makes any folder of ``labels.npz`` (the Occ3D layout,
``<scene>/<token>/labels.npz``) or of loose ``.npz`` frames loadable where they are: one scene per
folder of frames, in the order of their paths. The index says it has no poses (:attr:`SceneIndex.poses`),
so it serves reconstruction, statistics and pictures, and forecasting refuses it rather than assume the
ego stood still. Frames of another format (OpenOcc's, Waymo's, ...) are converted instead, with
``occworlds data convert`` (:mod:`occworlds.data.formats`).
"""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path

from .._io import sha256_file
from .._utils import positive_finite, shell_command
from ..contract import OccupancySpec
from .formats import OCC3D_NUSCENES, detect_format
from .formats.base import placeholder_poses
from .index import SceneIndex, SceneIndexError, SceneRecord, refuse_existing_index
from .labels import get_scheme
from .occ3d import read_frame

__all__ = ["index_frames"]


def index_frames(
    folder: str | Path, out: str | Path | None = None, *, voxel_size: float = 0.4, overwrite: bool = False
) -> SceneIndex:
    """Index every Occ3D ``.npz`` frame under `folder` (into `out`, default `folder`); `voxel_size` in metres.
    An index already in `out` is replaced only with `overwrite`. Each frame's sha256 is recorded, so that
    ``data check`` can tell when one is changed."""
    folder = Path(folder)
    out = Path(out) if out is not None else folder
    refuse_existing_index(out, overwrite)
    positive_finite(voxel_size, "voxel_size")
    frames = OCC3D_NUSCENES.find(folder) if folder.exists() else []
    if not frames:
        raise SceneIndexError(f"{folder} holds no .npz frames.")
    fmt = detect_format(frames[0].path)
    if fmt is not OCC3D_NUSCENES:
        raise SceneIndexError(
            f"{frames[0].path} is a frame of {fmt.title} (labels {fmt.scheme.describe()}), not of Occ3D-nuScenes "
            "(17 = free), which index-frames indexes in place: convert the folder instead, "
            f"{shell_command('occworlds', 'data', 'convert', folder, 'OUT', '--from', fmt.name)}."
        )
    grid = read_frame(frames[0].path, grid_size=None)["semantics"].shape
    spec = OccupancySpec.for_grid(grid, voxel_size=voxel_size)
    groups = defaultdict(list)
    for frame in frames:
        groups[frame.scene].append(frame)
    scenes = []
    for name, members in groups.items():
        entries = [
            {"token": f.token, "path": os.path.relpath(f.path.resolve(), out.resolve()), "sha256": sha256_file(f.path)}
            for f in members
        ]
        scenes.append(SceneRecord(name, entries, placeholder_poses(len(members))))
    index = SceneIndex(
        root=out,
        scenes=scenes,
        dataset=folder.resolve().name,
        grid={
            "size": list(spec.grid_size),
            "voxel_size": spec.voxel_size,
            "range": list(spec.point_cloud_range),
            **get_scheme("occ3d-nuscenes").grid_entry(),
        },
        source=f"frames of {folder}, indexed without ego poses",
        external_frames=not folder.resolve().is_relative_to(out.resolve()),
        poses=False,
    )
    index.save(out)
    return index
