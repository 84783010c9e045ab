"""Vertical cuts through the grid: the side (x-z) and front (y-z) planes through the ego."""

from __future__ import annotations

from typing import Literal

import numpy as np

from ..errors import InputError

__all__ = ["section"]


def section(semantics: np.ndarray, axis: Literal["side", "front"], *, index: int | None = None) -> np.ndarray:
    """A cut through (X, Y, Z) ids as a (Z, X) or (Z, Y) array of ids, row 0 the top layer.

    ``"side"`` is the x-z plane at column y = `index` (default: through the ego), forward to the right;
    ``"front"`` is the y-z plane at row x = `index`, seen from behind: the ego's left on the left.
    """
    X, Y, _ = semantics.shape
    if axis == "side":
        return semantics[:, Y // 2 if index is None else index, :].T[::-1]  # (Z, X): z up, x to the right
    if axis == "front":
        return semantics[X // 2 if index is None else index, :, :].T[::-1, ::-1]  # (Z, Y): z up, +y to the left
    raise InputError(f"axis must be 'side' or 'front', got {axis!r}.")
