"""Composite pictures: forecast against ground truth per horizon, error maps, legends, scene sheets."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from PIL import Image, ImageDraw

from ..contract import FRAME_RATE_HZ, OCC3D_CLASS_NAMES
from .bev import NUSCENES_LIDAR2EGO, TRAJECTORY_COLOURS, bev_classes, draw_bev, palette
from .slices import section
from .voxels import render_voxels

__all__ = ["ERROR_COLOURS", "error_image", "forecast_panel", "legend", "scene_sheet", "stack", "tile", "titled"]

# What the error map paints per bird's-eye column (top-most voxel of ground truth vs forecast).
ERROR_COLOURS = {
    "correct": (200, 200, 200),
    "wrong class": (255, 165, 0),
    "missed": (220, 0, 0),
    "false alarm": (30, 90, 255),
}
_PAD = 6
SHEET_PANEL = 400  # pixels across a scene sheet's bird's-eye view
SHEET_CUT_HEIGHT = 64  # pixels up a scene sheet's side and front cuts


def titled(image: Image.Image, text: str, height: int = 14) -> Image.Image:
    """`image` with a white strip above it holding `text`."""
    out = Image.new("RGB", (image.width, image.height + height), (255, 255, 255))
    out.paste(image, (0, height))
    ImageDraw.Draw(out).text((2, 1), text, fill=(0, 0, 0))
    return out


def tile(rows: Sequence[Sequence[Image.Image]], row_titles: Sequence[str] = ()) -> Image.Image:
    """Images in rows, with optional titles to the left of each row."""
    margin = 8 + 6 * max((len(t) for t in row_titles), default=0)
    cell_w = max(im.width for row in rows for im in row)
    heights = [max(im.height for im in row) for row in rows]
    width = margin + len(max(rows, key=len)) * (cell_w + _PAD)
    out = Image.new("RGB", (width, sum(heights) + _PAD * len(rows)), (255, 255, 255))
    draw = ImageDraw.Draw(out)
    y = 0
    for r, row in enumerate(rows):
        if r < len(row_titles):
            draw.text((2, y + heights[r] // 2), row_titles[r], fill=(0, 0, 0))
        for c, im in enumerate(row):
            out.paste(im, (margin + c * (cell_w + _PAD), y))
        y += heights[r] + _PAD
    return out


def stack(images: Sequence[Image.Image]) -> Image.Image:
    """Images one above the other on white, left-aligned."""

    out = Image.new("RGB", (max(im.width for im in images), sum(im.height for im in images)), (255, 255, 255))
    y = 0
    for im in images:
        out.paste(im, (0, y))
        y += im.height
    return out


def legend(
    classes: Iterable[int], *, columns: int = 4, extra: Mapping[str, tuple[int, int, int]] | None = None
) -> Image.Image:
    """Swatches and names of `classes` (Occ3D ids), then the `extra` {name: colour} entries."""
    colours = palette()
    entries = [(OCC3D_CLASS_NAMES[c], tuple(int(v) for v in colours[c])) for c in sorted(set(classes))]
    entries += list((extra or {}).items())
    cell, rows = 130, -(-len(entries) // columns)
    out = Image.new("RGB", (cell * columns, 16 * rows + 4), (255, 255, 255))
    draw = ImageDraw.Draw(out)
    for n, (name, colour) in enumerate(entries):
        x, y = (n % columns) * cell + 2, (n // columns) * 16 + 2
        draw.rectangle([x, y, x + 11, y + 11], fill=colour, outline=(0, 0, 0))
        draw.text((x + 16, y), name, fill=(0, 0, 0))
    return out


def error_image(truth: np.ndarray, forecast: np.ndarray, free_class: int = 17) -> np.ndarray:
    """(X, Y, Z) ground truth and forecast ids -> (X, Y, 3) uint8 bird's-eye error map, oriented as
    :func:`~occworlds.viz.bev_image` and coloured by :data:`ERROR_COLOURS`; white where both are free."""
    a, b = bev_classes(truth, free_class), bev_classes(forecast, free_class)
    out = np.full((*a.shape, 3), 255, np.uint8)
    occupied_a, occupied_b = a != free_class, b != free_class
    out[occupied_a & occupied_b & (a == b)] = ERROR_COLOURS["correct"]
    out[occupied_a & occupied_b & (a != b)] = ERROR_COLOURS["wrong class"]
    out[occupied_a & ~occupied_b] = ERROR_COLOURS["missed"]
    out[~occupied_a & occupied_b] = ERROR_COLOURS["false alarm"]
    return out[::-1, ::-1]


def forecast_panel(
    forecast: Sequence[np.ndarray],
    truth: Sequence[np.ndarray] | None = None,
    *,
    observed: np.ndarray | None = None,
    steps: Sequence[int] | None = None,
    planned: np.ndarray | None = None,
    true_path: np.ndarray | None = None,
    voxel_size: float = 0.4,
    scale: int = 3,
    lidar2ego: np.ndarray = NUSCENES_LIDAR2EGO,
    free_class: int = 17,
) -> Image.Image:
    """Bird's-eye views of forecast frames, one column each, with the ground truth above them and an
    error map below when `truth` is given, and a legend. `observed`, the last observed frame, opens
    the first row in a column of its own ("now"), so that a reader sees what the forecast started from.

    `steps` are the frames' places in the forecast (1 = the first future frame; default 1, 2, ...),
    which title the columns (+0.5 s per step at 2 Hz) and cut the trajectories: `planned` and
    `true_path` are (S, 2) lidar-frame positions, cumulative from the present.
    """
    steps = list(steps or range(1, len(forecast) + 1))
    titles = [f"+{step / FRAME_RATE_HZ:g} s" for step in steps]
    paths = {k: np.asarray(v) for k, v in (("ground truth", true_path), ("planned", planned)) if v is not None}

    def view(frame: np.ndarray, step: int, title: str) -> Image.Image:
        cut = {k: v[:step] for k, v in paths.items()}
        image = draw_bev(
            frame, voxel_size=voxel_size, scale=scale, trajectories=cut, lidar2ego=lidar2ego, free_class=free_class
        )
        return titled(image, title)

    rows, names = [], []
    if truth is not None:
        rows.append([view(t, s, title) for t, s, title in zip(truth, steps, titles)])
        names.append("truth")
    rows.append([view(f, s, title) for f, s, title in zip(forecast, steps, titles)])
    names.append("forecast")
    if truth is not None:
        errors = [error_image(t, f, free_class) for t, f in zip(truth, forecast)]
        rows.append([_upscale(e, scale) for e in errors])
        names.append("errors")
    if observed is not None:
        now = view(observed, 0, "now (last observed)")
        blank = Image.new("RGB", now.size, (255, 255, 255))
        rows = [[now if r == 0 else blank, *row] for r, row in enumerate(rows)]
    frames = [*forecast, *(truth or []), *([] if observed is None else [observed])]
    classes = np.unique(np.concatenate([np.unique(f) for f in frames]))
    extra = {k: TRAJECTORY_COLOURS[k] for k in paths}
    if truth is not None:
        extra.update(ERROR_COLOURS)
    return stack([tile(rows, names), legend([c for c in classes if c != free_class], extra=extra)])


def _upscale(image: np.ndarray, scale: int) -> Image.Image:
    return Image.fromarray(image).resize((image.shape[1] * scale, image.shape[0] * scale), Image.NEAREST)


def scene_sheet(semantics: np.ndarray, *, voxel_size: float = 0.4, free_class: int = 17) -> Image.Image:
    """One frame four ways: bird's-eye view, isometric 3D, side and front cuts through the ego, a legend."""
    X, Y, Z = semantics.shape
    scale = max(1, round(SHEET_PANEL / max(X, Y)))  # a bird's-eye view of about SHEET_PANEL pixels at any grid
    z_scale = max(scale, -(-SHEET_CUT_HEIGHT // Z))  # cuts at least SHEET_CUT_HEIGHT pixels tall
    top = titled(draw_bev(semantics, voxel_size=voxel_size, scale=scale, free_class=free_class), "bird's-eye view")
    iso = titled(render_voxels(semantics, cube=max(1, scale // 2), free_class=free_class), "3D (isometric)")
    cuts = {"scale": scale, "z_scale": z_scale, "free_class": free_class}
    side = titled(section(semantics, "side", **cuts), "side cut through the ego")
    front = titled(section(semantics, "front", **cuts), "front cut through the ego")
    present = [c for c in np.unique(semantics) if c != free_class]
    return stack([tile([[top, iso], [side, front]]), legend(present)])
