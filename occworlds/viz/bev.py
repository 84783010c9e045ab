"""Bird's-eye views of semantic occupancy as arrays: the top-most non-free voxel of every column, the
error map of a forecast against the truth, and the ego-frame geometry every picture is drawn in."""

from __future__ import annotations

import numpy as np

from ..data.geometry import NUSCENES_LIDAR_AXES
from .colours import ERROR_COLOURS, palette

__all__ = ["EGO_SIZE", "NUSCENES_LIDAR2EGO", "bev_classes", "bev_extent", "bev_image", "error_image", "lidar_to_ego"]

# The lidar frame (x right, y forward) -> the ego frame (x forward, y left) of nuScenes, rotation
# only: the trajectories of the contract are lidar-frame offsets; the grid is in the ego frame.
NUSCENES_LIDAR2EGO = NUSCENES_LIDAR_AXES  # where a picture has no lidar2ego of its own
EGO_SIZE = (4.084, 1.85)  # length, width in metres (ST-P3's ego box, as the planning metric)


def bev_classes(semantics: np.ndarray, free_class: int = 17) -> np.ndarray:
    """(X, Y, Z) ids -> (X, Y) id of the highest non-free voxel of each column (free if none)."""
    occupied = semantics != free_class
    top = semantics.shape[-1] - 1 - np.argmax(occupied[..., ::-1], axis=-1)  # highest occupied layer
    classes = np.take_along_axis(semantics, top[..., None], -1)[..., 0]
    return np.where(occupied.any(-1), classes, free_class)


def bev_image(
    semantics: np.ndarray, free_class: int = 17, background: tuple[int, int, int] = (255, 255, 255)
) -> np.ndarray:
    """(X, Y, Z) ids -> (X, Y, 3) uint8 image: rows are x (forward up after flipping), columns y.

    The image is oriented as a driver sees a map: the ego's forward (+x) points up and its left (+y)
    points left, so row 0 is the far front and column 0 the far left.
    """
    colours = palette().copy()
    colours[free_class] = background
    return colours[bev_classes(semantics, free_class)][::-1, ::-1]


def error_image(truth: np.ndarray, forecast: np.ndarray, free_class: int = 17) -> np.ndarray:
    """(X, Y, Z) ground truth and forecast ids -> (X, Y, 3) uint8 bird's-eye error map, oriented as
    :func:`bev_image` and coloured by :data:`~occworlds.viz.ERROR_COLOURS`; white where both are free."""
    a, b = bev_classes(truth, free_class), bev_classes(forecast, free_class)
    out = np.full((*a.shape, 3), 255, np.uint8)
    occupied_a, occupied_b = a != free_class, b != free_class
    out[occupied_a & occupied_b & (a == b)] = ERROR_COLOURS["correct"]
    out[occupied_a & occupied_b & (a != b)] = ERROR_COLOURS["wrong class"]
    out[occupied_a & ~occupied_b] = ERROR_COLOURS["missed"]
    out[~occupied_a & occupied_b] = ERROR_COLOURS["false alarm"]
    return out[::-1, ::-1]


def bev_extent(grid: tuple[int, int], voxel_size: float) -> tuple[float, float, float, float]:
    """Where a :func:`bev_image` of an (X, Y) grid lies in ego-frame metres, as matplotlib's ``imshow``
    takes it (left, right, bottom, top): +y (the ego's left) on the left, +x (forward) up, the ego at 0."""
    X, Y = grid
    return Y * voxel_size / 2, -Y * voxel_size / 2, -X * voxel_size / 2, X * voxel_size / 2


def lidar_to_ego(points: np.ndarray, lidar2ego: np.ndarray = NUSCENES_LIDAR2EGO) -> np.ndarray:
    """(N, 2) lidar-frame positions in metres -> (N, 2) ego-frame (forward, left) positions in metres."""
    return np.asarray(points, float).reshape(-1, 2) @ lidar2ego[:2, :2].T + lidar2ego[:2, 3]
