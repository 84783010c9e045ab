"""Where the ground lies in z: what a crop puts on the model's ground layer.

Sources put the road at different heights: layer 0 in one Occ3D-nuScenes frame, layers 0..5 (most at 2)
in another, on a slope; about layer 6 in SurroundOcc's lidar-centred grid. Two measures serve a crop:

- :func:`ground_layer`, one layer for a scene: each column gives the height of its road surface (the
  lowest layer holding road, :func:`road_surface`), and the ground layer is the lowest layer holding the
  surface of at least ``MIN_ROAD_SHARE`` of the road's columns. Shifting a scene rigidly by it keeps all
  of a sloped road in the grid, above the model's ground rather than cut below it, and a few stray
  voxels under the road do not count. A majority vote over the road's voxels would instead cut the
  third of a sloped road that lies lower.
- :func:`ground_height`, one layer per column: the lowest voxel of a ground class (road, other flat,
  sidewalk, terrain) in each column, columns without one (under a car, a building, a tree) taking the
  nearest column's. Shifting each column by it lands the whole ground on the model's layer, on slopes
  and ramps too, and keeps what stands on it: heights are then counted from the ground.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MIN_ROAD_SHARE", "ground_height", "ground_layer", "road_surface"]

MIN_ROAD_SHARE = 0.05  # of the road's columns; docs/design-decisions.md, "The ground under a crop"


def road_surface(semantics: np.ndarray, road: int) -> np.ndarray:
    """``(X, Y)`` int64: the lowest layer holding `road` in each column of a ``(X, Y, Z)`` frame, -1 where none."""
    is_road = semantics == road
    return np.where(is_road.any(-1), is_road.argmax(-1), -1)


def ground_layer(surfaces: list[np.ndarray], min_share: float = MIN_ROAD_SHARE) -> int | None:
    """The lowest layer holding the road surface (:func:`road_surface`) of at least `min_share` of the
    road's columns over `surfaces`; None where no column holds road."""
    layers = np.concatenate([s[s >= 0].reshape(-1) for s in surfaces]) if surfaces else np.zeros(0, np.int64)
    if not layers.size:
        return None
    share = np.bincount(layers) / layers.size
    return int(np.flatnonzero(share >= min(min_share, share.max()))[0])


def ground_height(semantics: np.ndarray, ground: list[int]) -> np.ndarray | None:
    """``(X, Y)`` int64: the lowest layer holding one of the `ground` classes in each column of a
    ``(X, Y, Z)`` frame, a column without one taking the value of the nearest column that has one (in
    steps of one column); None where no column holds ground."""
    is_ground = np.isin(semantics, ground)
    height = np.where(is_ground.any(-1), is_ground.argmax(-1), -1)
    if not (height >= 0).any():
        return None
    while (height < 0).any():  # grow the known heights into the unknown columns, one ring at a time
        grown = height.copy()
        for axis, step in ((0, 1), (0, -1), (1, 1), (1, -1)):
            shifted = np.roll(height, step, axis)
            edge = [slice(None)] * 2
            edge[axis] = 0 if step == 1 else -1
            shifted[tuple(edge)] = -1  # np.roll wraps around: nothing comes in over the border
            take = (grown < 0) & (shifted >= 0)
            grown[take] = shifted[take]
        height = grown
    return height
