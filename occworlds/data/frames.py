"""Indexing a folder of bare Occ3D frames, without the ego poses a converter would bring.

``occworlds data index-frames FOLDER`` makes any folder of ``labels.npz`` (the Occ3D layout,
``<scene>/<token>/labels.npz``) or of loose ``.npz`` frames loadable: one scene per folder of frames, in
the order of their paths. The index says it has no poses (:attr:`SceneIndex.poses`), so it serves
reconstruction, statistics and pictures, and forecasting refuses it rather than assume the ego stood still.
"""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from ..contract import OccupancySpec
from .index import SceneIndex, SceneIndexError, SceneRecord, empty_boxes
from .occ3d import read_frame

__all__ = ["index_frames"]


def index_frames(folder: str | Path, out: str | Path | None = None, *, voxel_size: float = 0.4) -> SceneIndex:
    """Index every ``.npz`` frame under `folder` (into `out`, default `folder`); `voxel_size` in metres."""
    folder = Path(folder)
    out = Path(out) if out is not None else folder
    paths = sorted(p for p in folder.rglob("*.npz") if p.name != "index.npz")
    if not paths:
        raise SceneIndexError(f"{folder} holds no .npz frames.")
    groups: dict[Path, list[Path]] = defaultdict(list)
    for path in paths:  # <scene>/<token>/labels.npz, or loose <scene>/<token>.npz
        groups[path.parent.parent if path.name == "labels.npz" else path.parent].append(path)
    grid = read_frame(paths[0], grid_size=None)["semantics"].shape
    spec = OccupancySpec.for_grid(grid, voxel_size=voxel_size)
    scenes = []
    for scene_folder, frames in groups.items():
        T = len(frames)
        arrays = {
            "rel_poses": np.zeros((T, 2), np.float32),
            "commands": np.tile(np.eye(3, dtype=np.float32)[2], (T, 1)),  # go straight: a placeholder
            "ego2global": np.tile(np.eye(4), (T, 1, 1)),
            "lidar2ego": np.tile(np.eye(4), (T, 1, 1)),
            **empty_boxes(T),
        }
        entries = [
            {
                "token": f.parent.name if f.name == "labels.npz" else f.stem,
                "path": os.path.relpath(f.resolve(), out.resolve()),
                "timestamp": 0,
            }
            for f in frames
        ]
        name = scene_folder.name if scene_folder != folder else folder.resolve().name
        scenes.append(SceneRecord(name, entries, arrays))
    index = SceneIndex(
        root=out,
        scenes=scenes,
        dataset=folder.resolve().name,
        grid={
            "size": list(spec.grid_size),
            "voxel_size": spec.voxel_size,
            "range": list(spec.point_cloud_range),
            "num_classes": spec.num_classes,
            "free_class": spec.free_class,
            "class_names": list(spec.class_names),
        },
        source=f"frames of {folder}, indexed without ego poses",
        external_frames=not folder.resolve().is_relative_to(out.resolve()),
        poses=False,
    )
    index.save(out)
    return index
