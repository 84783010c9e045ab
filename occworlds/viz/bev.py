"""Bird's-eye views of semantic occupancy: the top-most non-free voxel of every column, in colour."""

from __future__ import annotations

import numpy as np

from ..contract import OCC3D_PALETTE

__all__ = ["bev_classes", "bev_image", "palette"]


def palette() -> np.ndarray:
    """(18, 3) uint8 RGB colours of the Occ3D classes (the nuScenes-occupancy palette)."""
    return np.array(OCC3D_PALETTE, np.uint8)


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
