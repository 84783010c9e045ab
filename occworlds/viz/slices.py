"""Vertical cuts through the grid: the side (x-z) and front (y-z) planes through the ego."""

from __future__ import annotations

from typing import Literal

import numpy as np
from PIL import Image

from ..errors import InputError
from .bev import palette

__all__ = ["section"]


def section(
    semantics: np.ndarray,
    axis: Literal["side", "front"],
    *,
    index: int | None = None,
    scale: int = 4,
    z_scale: int | None = None,
    free_class: int = 17,
    background: tuple[int, int, int] = (255, 255, 255),
) -> Image.Image:
    """A cut through (X, Y, Z) ids, z up, `scale` pixels per voxel across and `z_scale` (default
    `scale`) up: a grid of 16 layers needs the stretch to be seen.

    ``"side"`` is the x-z plane at column y = `index` (default: through the ego), forward to the right;
    ``"front"`` is the y-z plane at row x = `index`, seen from behind: the ego's left on the left.
    """
    X, Y, _ = semantics.shape
    colours = palette().copy()
    colours[free_class] = background
    if axis == "side":
        cut = semantics[:, Y // 2 if index is None else index, :].T[::-1]  # (Z, X): z up, x to the right
    elif axis == "front":
        cut = semantics[X // 2 if index is None else index, :, :].T[::-1, ::-1]  # (Z, Y): z up, +y to the left
    else:
        raise InputError(f"axis must be 'side' or 'front', got {axis!r}.")
    image = Image.fromarray(colours[cut])
    return image.resize((image.width * scale, image.height * (z_scale or scale)), Image.NEAREST)
