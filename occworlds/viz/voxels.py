"""A 3D picture of occupancy without a GPU or a display: isometric voxels drawn far to near.

Mayavi, which occupancy repos use, fails to install and cannot run headless (OccWorld issue #36).
Here every visible face of every occupied voxel is a shaded polygon, projected with a 2:1 isometric
view from behind and to the right of the ego, above it, and painted in order of distance (the
painter's algorithm): exact for unit cubes on a grid, and Pillow is all it needs.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from .bev import EGO_SIZE
from .colours import palette

__all__ = ["EGO_HEIGHT", "ego_ground", "render_voxels"]

EGO_HEIGHT = 1.5  # metres: the outline of the ego in 3D views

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
    voxel_size: float | None = 0.4,
) -> Image.Image:
    """(X, Y, Z) ids -> an isometric picture, `cube` pixels per voxel edge; the ego's forward points
    up and to the right. With `voxel_size` (metres), the ego is outlined where it stands: a box of
    :data:`~occworlds.viz.bev.EGO_SIZE`, :data:`EGO_HEIGHT` tall, on the ground under the grid's centre."""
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
    if voxel_size is not None:
        for edge in _ego_edges(occupied, voxel_size):
            draw.line([tuple(p) for p in _project(edge, cube) + offset], fill=(0, 0, 0), width=max(1, cube // 3))
    return image


def _footprint(shape: tuple[int, ...], voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """The ego box's lowest and highest (x, y) grid coordinates: centred on the grid."""
    centre, half = np.array(shape[:2]) / 2, np.array(EGO_SIZE) / voxel_size / 2
    return centre - half, centre + half


def ego_ground(occupied: np.ndarray, voxel_size: float) -> float:
    """The layer the ego stands on, in voxels: the median top of the occupied columns under its box
    (the road), 0 where there are none. The grid is centred on the ego."""
    Z = occupied.shape[2]
    lo, hi = _footprint(occupied.shape, voxel_size)
    under = occupied[int(lo[0]) : int(np.ceil(hi[0])), int(lo[1]) : int(np.ceil(hi[1]))]
    tops = Z - np.argmax(under[..., ::-1], -1)[under.any(-1)]  # the layer above each column's highest voxel
    return float(np.median(tops)) if tops.size else 0.0


def _ego_edges(occupied: np.ndarray, voxel_size: float) -> np.ndarray:
    """(12, 2, 3) grid coordinates of the edges of the ego's box, standing on :func:`ego_ground`."""
    lo, hi = _footprint(occupied.shape, voxel_size)
    ground = ego_ground(occupied, voxel_size)
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (ground, ground + EGO_HEIGHT / voxel_size)]
    )
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]  # differ in one axis
    return np.array([[corners[a], corners[b]] for a, b in pairs])
