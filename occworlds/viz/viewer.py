"""The 3D viewer: one self-contained HTML file (three.js inlined, the frames inside) that opens offline
in any browser, to orbit a scene or a forecast, scrub through its times and compare it with the truth.

Each frame travels as its (X, Y, Z) uint8 ids, deflated and base64-encoded: an Occ3D frame is mostly
free space and shrinks 30-100 times; the page inflates it with the browser's own
``DecompressionStream`` and draws the voxels that have a face to show as instanced cubes.
``web/`` holds the page (``viewer.html``, ``viewer.js``) and ``three.bundle.js``, built from the npm
registry's three.js by ``web/package.json`` (``npm ci && npm run build`` there; its licence beside it).
"""

from __future__ import annotations

import base64
import json
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..contract import OCC3D_CLASS_NAMES
from ..errors import InputError
from .bev import EGO_SIZE, NUSCENES_LIDAR2EGO, lidar_to_ego
from .colours import ERROR_COLOURS, palette, trajectory_colour
from .voxels import EGO_HEIGHT, ego_ground

__all__ = ["ViewerTime", "write_viewer"]


@dataclass(frozen=True)
class ViewerTime:
    """One position of the viewer's time slider: its label, the frames there (the truth or the
    observation, and the forecast; either may be absent) and `step`, its place in the forecast (0 = the
    present, negative = observed), up to which the trajectories are drawn."""

    label: str
    truth: np.ndarray | None = None
    forecast: np.ndarray | None = None
    step: int = 0


def _hex(colour: Sequence[int]) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in colour)


def _packed(grid: np.ndarray) -> str:
    return base64.b64encode(zlib.compress(np.ascontiguousarray(grid, np.uint8).tobytes(), 6)).decode("ascii")


def _web(name: str) -> str:
    return (resources.files("occworlds.viz") / "web" / name).read_text(encoding="utf-8")


def _inline(code: str) -> str:
    """`code` safe inside a ``<script>`` element: no ``</script`` can end it early."""
    return code.replace("</script", "<\\/script")


def write_viewer(
    path: str | Path,
    times: Sequence[ViewerTime],
    *,
    title: str,
    voxel_size: float = 0.4,
    trajectories: Mapping[str, np.ndarray] | None = None,
    lidar2ego: np.ndarray = NUSCENES_LIDAR2EGO,
    free_class: int = 17,
) -> Path:
    """Write the viewer of `times` (Occ3D ids, one (X, Y, Z) grid) to `path` (an ``.html`` file).

    `trajectories` ({label: (S, 2) lidar-frame positions, cumulative from the present}) are drawn from the
    ego at each forecast time up to its step; the ego's box stands on the road at the grid's centre.
    """
    path = Path(path)
    if path.suffix != ".html":
        raise InputError(f"{path}: the viewer is one .html file; give a path ending in .html.")
    grids = [g for t in times for g in (t.truth, t.forecast) if g is not None]
    if not grids:
        raise InputError("The viewer needs at least one frame: every time has neither truth nor forecast.")
    shapes = {g.shape for g in grids}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3:
        raise InputError(f"The viewer's frames must be (X, Y, Z) grids of one shape; got {sorted(shapes)}.")
    packed: list[str] = []

    def add(grid: np.ndarray | None) -> int | None:
        if grid is None:
            return None
        packed.append(_packed(grid))
        return len(packed) - 1

    shape = grids[0].shape
    colours = palette()
    occupied = grids[0] != free_class
    data = {
        "title": title,
        "grid": list(shape),
        "voxel_size": voxel_size,
        "free": free_class,
        "classes": [
            {"id": c, "name": name.replace("_", " "), "colour": _hex(colours[c])}
            for c, name in enumerate(OCC3D_CLASS_NAMES)
            if c != free_class
        ],
        "errors": {name: _hex(c) for name, c in ERROR_COLOURS.items()},
        "times": [
            {"label": t.label, "step": t.step, "truth": add(t.truth), "forecast": add(t.forecast)} for t in times
        ],
        "grids": packed,
        "trajectories": {
            label: {
                "colour": _hex(trajectory_colour(label)),
                "points": lidar_to_ego(points, lidar2ego).round(3).tolist(),  # (S, 2) forward, left
            }
            for label, points in (trajectories or {}).items()
        },
        "ego": {"size": [*EGO_SIZE, EGO_HEIGHT], "ground": ego_ground(occupied, voxel_size) * voxel_size},
    }
    page = _web("viewer.html")
    for slot, code in (
        ("/*THREE*/", _web("three.bundle.js")),
        ("/*VIEWER*/", _web("viewer.js")),
        ("/*DATA*/", json.dumps(data, separators=(",", ":")).replace("<", "\\u003c")),  # still JSON
    ):
        page = page.replace(slot, _inline(code), 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page, encoding="utf-8")
    return path
