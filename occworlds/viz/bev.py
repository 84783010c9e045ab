"""Bird's-eye views of semantic occupancy: the top-most non-free voxel of every column, in colour,
with the ego vehicle and trajectories drawn on it."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from PIL import Image, ImageDraw

from ..contract import OCC3D_CLASS_NAMES, OCC3D_PALETTE
from ..data.geometry import NUSCENES_LIDAR_AXES

__all__ = [
    "EGO_SIZE",
    "NUSCENES_LIDAR2EGO",
    "TRAJECTORY_COLOURS",
    "bev_classes",
    "bev_image",
    "draw_bev",
    "lidar_to_pixels",
    "palette",
]

# The lidar frame (x right, y forward) -> the ego frame (x forward, y left) of nuScenes, rotation
# only: the trajectories of the contract are lidar-frame offsets; the grid is in the ego frame.
NUSCENES_LIDAR2EGO = NUSCENES_LIDAR_AXES  # where a picture has no lidar2ego of its own
EGO_SIZE = (4.084, 1.85)  # length, width in metres (ST-P3's ego box, as the planning metric)
TRAJECTORY_COLOURS = {"ground truth": (0, 160, 0), "planned": (0, 0, 0)}


# The darkest a class colour may be kept at against the white background: luma 0.75 keeps OccWorld's
# hues recognisable while manmade (230, 230, 250), luma 0.91, was nearly invisible on white.
MAX_LUMA = 0.75


def palette() -> np.ndarray:
    """(18, 3) uint8 RGB colours of the Occ3D classes: the nuScenes-occupancy palette (OccWorld's), each
    colour too light to see on the white background (luma above ``MAX_LUMA``) darkened to it. The free
    class keeps its white, which every view paints as background anyway."""
    colours = np.array(OCC3D_PALETTE, np.float64)
    luma = colours @ np.array([0.299, 0.587, 0.114]) / 255
    dim = np.minimum(1.0, MAX_LUMA / np.maximum(luma, 1e-6))
    dim[OCC3D_CLASS_NAMES.index("free")] = 1.0
    return np.round(colours * dim[:, None]).astype(np.uint8)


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


def lidar_to_pixels(
    points: np.ndarray,
    grid: tuple[int, int],
    voxel_size: float,
    scale: int = 1,
    lidar2ego: np.ndarray = NUSCENES_LIDAR2EGO,
) -> np.ndarray:
    """(N, 2) lidar-frame positions in metres -> (N, 2) (column, row) pixel coordinates of a
    :func:`bev_image` of a `grid` (X, Y) upscaled `scale` times. The grid is centred on the ego origin."""
    X, Y = grid
    ego = np.asarray(points, float) @ lidar2ego[:2, :2].T + lidar2ego[:2, 3]  # (N, 2) forward, left
    rows = X - (ego[:, 0] / voxel_size + X / 2)  # continuous: voxel i's centre lands on row X - 1 - i + 0.5
    cols = Y - (ego[:, 1] / voxel_size + Y / 2)
    return np.stack([cols, rows], 1) * scale


def draw_bev(
    semantics: np.ndarray,
    *,
    voxel_size: float = 0.4,
    scale: int = 4,
    trajectories: Mapping[str, np.ndarray] | None = None,
    lidar2ego: np.ndarray = NUSCENES_LIDAR2EGO,
    free_class: int = 17,
    ego: bool = True,
) -> Image.Image:
    """A bird's-eye view of (X, Y, Z) ids, `scale` pixels per voxel, with the ego box (black outline)
    and `trajectories` ({label: (S, 2) lidar-frame positions}, drawn as dotted lines from the ego;
    known labels take :data:`TRAJECTORY_COLOURS`)."""
    X, Y, _ = semantics.shape
    image = Image.fromarray(bev_image(semantics, free_class)).resize((Y * scale, X * scale), Image.NEAREST)
    draw = ImageDraw.Draw(image)
    if ego:
        length, width = EGO_SIZE
        corners = np.array([[length / 2, width / 2], [length / 2, -width / 2], [-length / 2, -width / 2]])
        corners = np.concatenate([corners, [[-length / 2, width / 2]]])  # (4, 2) forward, left in the ego frame
        ego_frame = np.eye(4)  # the corners are in the ego frame already
        pixels = lidar_to_pixels(corners, (X, Y), voxel_size, scale, ego_frame)
        draw.polygon([tuple(p) for p in pixels], outline=(0, 0, 0), width=max(1, scale // 2))
    origin = lidar_to_pixels(np.zeros((1, 2)), (X, Y), voxel_size, scale, lidar2ego)
    for label, points in (trajectories or {}).items():
        colour = TRAJECTORY_COLOURS.get(label, (0, 0, 255))
        pixels = np.concatenate([origin, lidar_to_pixels(points, (X, Y), voxel_size, scale, lidar2ego)])
        draw.line([tuple(p) for p in pixels], fill=colour, width=max(1, scale // 2))
        r = max(1.5, scale * 0.6)
        for c, rr in pixels[1:]:
            draw.ellipse([c - r, rr - r, c + r, rr + r], fill=colour)
    return image
