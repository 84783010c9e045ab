"""A 3D picture of occupancy without a GPU or a display: isometric voxels drawn far to near.

Mayavi, which occupancy repos use, fails to install and cannot run headless (OccWorld issue #36).
Here every visible face of every occupied voxel is a shaded polygon, projected with a 2:1 isometric
view from behind and to the right of the ego, above it, and painted in order of distance (the
painter's algorithm): exact for unit cubes on a grid, and Pillow is all it needs.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from .bev import palette

__all__ = ["render_voxels"]

# Faces a viewer at (-x, -y, +z) sees: (neighbour offset that must be free, corner offsets, shade).
_FACES = (
    ((0, 0, 1), ((0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)), 1.0),  # top
    ((-1, 0, 0), ((0, 0, 0), (0, 1, 0), (0, 1, 1), (0, 0, 1)), 0.78),  # rear (towards -x)
    ((0, -1, 0), ((0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)), 0.62),  # right (towards -y)
)


def _project(points: np.ndarray, cube: int) -> np.ndarray:
    """(..., 3) grid coordinates (x, y, z) -> (..., 2) screen (u, v): +x up-right, +y up-left, +z up."""
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return np.stack([(x - y) * cube, -(x + y) * cube / 2 - z * cube], -1)


def render_voxels(
    semantics: np.ndarray,
    *,
    cube: int = 4,
    free_class: int = 17,
    background: tuple[int, int, int] = (255, 255, 255),
) -> Image.Image:
    """(X, Y, Z) ids -> an isometric picture, `cube` pixels per voxel edge; the ego's forward points
    up and to the right."""
    X, Y, Z = semantics.shape
    occupied = semantics != free_class
    padded = np.pad(occupied, 1)  # outside the grid counts as free, so border faces are drawn
    colours = palette().astype(float)
    polygons, depths, fills = [], [], []
    for (di, dj, dk), corners, shade in _FACES:
        neighbour = padded[1 + di : 1 + di + X, 1 + dj : 1 + dj + Y, 1 + dk : 1 + dk + Z]
        i, j, k = np.nonzero(occupied & ~neighbour)  # faces not hidden by their neighbour
        origin = np.stack([i, j, k], 1)[:, None, :]  # (N, 1, 3)
        polygons.append(_project(origin + np.array(corners)[None], cube))  # (N, 4, 2)
        depths.append(i + j - k)  # distance along the view direction; larger is farther
        fills.append(colours[semantics[i, j, k]] * shade)
    polygons, depths, fills = np.concatenate(polygons), np.concatenate(depths), np.concatenate(fills)
    corners = _project(np.array([[0, 0, 0], [X, 0, 0], [0, Y, 0], [X, Y, Z], [0, 0, Z]]), cube)
    offset = -corners.min(0)
    width, height = (corners.max(0) + offset + 1).astype(int)
    image = Image.new("RGB", (int(width), int(height)), background)
    draw = ImageDraw.Draw(image)
    for n in np.argsort(-depths, kind="stable"):  # far to near
        draw.polygon([tuple(p) for p in polygons[n] + offset], fill=tuple(int(c) for c in fills[n]))
    return image
