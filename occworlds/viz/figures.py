"""Figures for papers and slides, drawn with matplotlib: bird's-eye tiles in metres with the ego, the
trajectories and a scale bar, forecast-versus-truth panels, scene sheets, 3D views, each with a legend.

One layout serves the panel, the GIF and the video: a column per time, the truth above the forecast
above the error map. Figures are matplotlib ``Figure`` objects (no pyplot state, headless on Agg);
:func:`save_figure` writes PNG at any DPI, SVG or PDF.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from ..contract import OCC3D_CLASS_NAMES
from ..errors import InputError
from .bev import EGO_SIZE, NUSCENES_LIDAR2EGO, bev_extent, bev_image, error_image, lidar_to_ego
from .colours import ERROR_COLOURS, palette, trajectory_colour
from .slices import section
from .voxels import render_voxels

__all__ = [
    "FIGURE_FORMATS",
    "Column",
    "Drawing",
    "figure_pixels",
    "figure_rows",
    "forecast_figure",
    "legend_handles",
    "present_classes",
    "save_figure",
    "scene_figure",
    "voxels_figure",
]

FIGURE_FORMATS = (".png", ".svg", ".pdf")
TILE_INCHES = 2.4  # the side of one bird's-eye tile
ROWS = ("truth", "forecast", "errors")


def _rgb(colour: Sequence[int]) -> tuple[float, ...]:
    return tuple(c / 255 for c in colour)


@dataclass(frozen=True)
class Column:
    """One time of a forecast figure: its title, the frames drawn in the truth and forecast rows (either
    may be absent; the error map is drawn where both are there) and `step`, its place in the forecast
    (0 = the present), up to which the trajectories are drawn."""

    title: str
    truth: np.ndarray | None = None
    forecast: np.ndarray | None = None
    step: int = 0


@dataclass(frozen=True, eq=False)
class Drawing:
    """What every tile of one figure shares: the grid's metres, the frame the trajectories are in, the
    trajectories themselves ({label: (S, 2) lidar-frame positions, cumulative from the present})."""

    voxel_size: float = 0.4
    lidar2ego: np.ndarray = field(default_factory=NUSCENES_LIDAR2EGO.copy)
    trajectories: Mapping[str, np.ndarray] | None = None
    free_class: int = 17


def _scale_bar_metres(width: float) -> float:
    """A round length near a fifth of `width` metres."""
    return max((m for m in (0.5, 1, 2, 5, 10, 20, 50, 100) if m <= width / 4), default=0.5)


def draw_tile(ax: Axes, image: np.ndarray, grid: tuple[int, int], drawing: Drawing, step: int) -> None:
    """A bird's-eye `image` (X, Y, 3) in `ax`, in ego-frame metres, with the ego box, the trajectories up
    to `step` and a scale bar."""
    extent = bev_extent(grid, drawing.voxel_size)
    ax.imshow(image, extent=extent, interpolation="none")
    length, width = EGO_SIZE
    ax.add_patch(Rectangle((-width / 2, -length / 2), width, length, fill=False, edgecolor="black", linewidth=1.2))
    for label, points in (drawing.trajectories or {}).items() if step else ():  # the present has no path yet
        path = np.concatenate([np.zeros((1, 2)), lidar_to_ego(points[:step], drawing.lidar2ego)])  # (S + 1, 2)
        colour = _rgb(trajectory_colour(label))
        ax.plot(path[:, 1], path[:, 0], color=colour, linewidth=1.2, marker="o", markersize=2.5)
    ax.set_xlim(extent[:2])
    ax.set_ylim(extent[2:])
    metres = _scale_bar_metres(extent[0] - extent[1])
    bar = AnchoredSizeBar(ax.transData, -metres, f"{metres:g} m", "lower right", frameon=False, size_vertical=0)
    bar.size_bar.get_children()[0].set_linewidth(2)  # the bar itself, under its label
    ax.add_artist(bar)


def legend_handles(
    classes: Sequence[int], trajectories: Sequence[str] = (), errors: bool = False
) -> list[Patch | Line2D]:
    """Legend entries: a swatch per class (Occ3D ids), a line per trajectory, a swatch per error kind."""
    colours = palette()
    handles: list[Patch | Line2D] = [
        Patch(
            facecolor=_rgb(colours[c]), edgecolor="black", linewidth=0.5, label=OCC3D_CLASS_NAMES[c].replace("_", " ")
        )
        for c in sorted({int(c) for c in classes})
    ]
    handles.append(Patch(facecolor="none", edgecolor="black", label="ego"))
    handles += [
        Line2D([], [], color=_rgb(trajectory_colour(t)), marker="o", markersize=3, label=t) for t in trajectories
    ]
    if errors:
        handles += [Patch(facecolor=_rgb(c), label=name) for name, c in ERROR_COLOURS.items()]
    return handles


def present_classes(frames: Sequence[np.ndarray], free_class: int = 17) -> list[int]:
    """The classes other than free in any of `frames`."""
    classes = np.unique(np.concatenate([np.unique(f) for f in frames])) if frames else []
    return [int(c) for c in classes if c != free_class]


def _add_legend(fig: Figure, handles: list, columns: int) -> None:
    fig.legend(handles=handles, loc="outside lower center", ncol=columns, frameon=False, fontsize="small")


def figure_rows(columns: Sequence[Column]) -> list[str]:
    """The rows `columns` fill, in :data:`ROWS`' order: the errors where some column has both frames."""
    has = {
        "truth": any(c.truth is not None for c in columns),
        "forecast": any(c.forecast is not None for c in columns),
        "errors": any(c.truth is not None and c.forecast is not None for c in columns),
    }
    return [r for r in ROWS if has[r]]


def forecast_figure(
    columns: Sequence[Column],
    drawing: Drawing,
    *,
    rows: Sequence[str] | None = None,
    classes: Sequence[int] | None = None,
    tile: float = TILE_INCHES,
) -> Figure:
    """A column per time, the truth above the forecast above the error map (where both are given), a
    legend below. `rows` and `classes` (the legend's, default: those in the frames) fix what the frames
    of an animation show, so that all keep one layout."""
    rows = list(rows or figure_rows(columns))
    unknown = set(rows) - set(ROWS)
    if unknown:
        raise InputError(f"rows must be among {ROWS}, got {sorted(unknown)}.")
    frames = [f for c in columns for f in (c.truth, c.forecast) if f is not None]
    if not frames:
        raise InputError("A forecast figure needs at least one frame: every column has neither truth nor forecast.")
    X, Y, _ = frames[0].shape
    fig = Figure(figsize=(tile * len(columns) + 0.6, tile * X / Y * len(rows) + 1.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), len(columns), squeeze=False, sharex=True, sharey=True)
    drawn = np.zeros(axes.shape, bool)
    for c, column in enumerate(columns):
        cells = {"truth": column.truth, "forecast": column.forecast}
        for r, row in enumerate(rows):
            if row == "errors":
                both = column.truth is not None and column.forecast is not None
                image = error_image(column.truth, column.forecast, drawing.free_class) if both else None
            else:
                image = None if cells[row] is None else bev_image(cells[row], drawing.free_class)
            if image is None:
                axes[r, c].set_axis_off()
                continue
            draw_tile(axes[r, c], image, (X, Y), drawing, column.step)
            drawn[r, c] = True
    for (r, c), ax in np.ndenumerate(axes):  # titles atop each column, labels on the outer tiles only
        if not drawn[r, c]:
            continue
        if not drawn[:r, c].any():
            ax.set_title(columns[c].title, fontsize="medium")
        first, last = not drawn[r, :c].any(), not drawn[r + 1 :, c].any()
        ax.tick_params(labelleft=first, labelbottom=last)  # shared axes hid them by grid position
        if first:
            ax.set_ylabel(f"{rows[r]}\nforward (m)")
        if last:
            ax.set_xlabel("left (m)")
    handles = legend_handles(
        present_classes(frames, drawing.free_class) if classes is None else classes,
        list((drawing.trajectories or {}).keys()),
        "errors" in rows,
    )
    _add_legend(fig, handles, 2 if len(columns) == 1 else min(6, 3 * len(columns)))
    return fig


def scene_figure(semantics: np.ndarray, drawing: Drawing | None = None) -> Figure:
    """One frame four ways: bird's-eye view, isometric 3D, side and front cuts through the ego, a legend."""
    drawing = drawing or Drawing()
    X, Y, Z = semantics.shape
    fig = Figure(figsize=(2 * TILE_INCHES * 1.4, 2 * TILE_INCHES * 1.4 * 0.75 + 0.8), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2, height_ratios=[1, 0.5])
    top = fig.add_subplot(grid[0, 0])
    draw_tile(top, bev_image(semantics, drawing.free_class), (X, Y), drawing, 0)
    top.set(title="bird's-eye view", xlabel="left (m)", ylabel="forward (m)")
    iso = fig.add_subplot(grid[0, 1])
    cube = max(1, round(400 / max(X, Y)))
    iso.imshow(
        np.asarray(render_voxels(semantics, cube=cube, free_class=drawing.free_class, voxel_size=drawing.voxel_size))
    )
    iso.set_title("3D, from behind on the right")
    iso.set_axis_off()
    colours = palette().copy()
    colours[drawing.free_class] = 255
    v = drawing.voxel_size
    for place, axis, across, label in ((grid[1, 0], "side", X, "forward (m)"), (grid[1, 1], "front", Y, "left (m)")):
        ax = fig.add_subplot(place)
        half = across * v / 2
        left, right = (-half, half) if axis == "side" else (half, -half)  # the front cut has the ego's left on the left
        ax.imshow(colours[section(semantics, axis)], extent=(left, right, 0, Z * v), interpolation="none")
        stretch = max(1.0, round(across / Z / 4))  # a cut a quarter as tall as it is wide
        ax.set_aspect(stretch)
        ax.set(xlabel=label, ylabel=f"height (m, x{stretch:g})", title=f"{axis} cut through the ego")
    _add_legend(fig, legend_handles(present_classes([semantics], drawing.free_class)), 4)
    return fig


def voxels_figure(frames: Sequence[tuple[str, np.ndarray]], drawing: Drawing | None = None) -> Figure:
    """3D views of titled (X, Y, Z) frames, one above the other (the truth first), with the ego and a legend."""
    drawing = drawing or Drawing()
    X, Y, _ = frames[0][1].shape
    cube = max(1, round(400 / max(X, Y)))
    fig = Figure(figsize=(TILE_INCHES * 2, TILE_INCHES * 1.3 * len(frames) + 0.8), layout="constrained")
    FigureCanvasAgg(fig)
    for n, (title, frame) in enumerate(frames):
        ax = fig.add_subplot(len(frames), 1, n + 1)
        ax.imshow(
            np.asarray(render_voxels(frame, cube=cube, free_class=drawing.free_class, voxel_size=drawing.voxel_size))
        )
        ax.set_title(title)
        ax.set_axis_off()
    _add_legend(fig, legend_handles(present_classes([f for _, f in frames], drawing.free_class)), 4)
    return fig


def save_figure(fig: Figure, path: str | Path, *, dpi: float = 150) -> Path:
    """Write `fig` as PNG (at `dpi`), SVG or PDF, after `path`'s suffix."""
    path = Path(path)
    if path.suffix not in FIGURE_FORMATS:
        raise InputError(f"{path}: a figure is written as one of {', '.join(FIGURE_FORMATS)}; got {path.suffix!r}.")
    path.parent.mkdir(parents=True, exist_ok=True)
    # Text stays text in an SVG (searchable, editable) and TrueType in a PDF, as journals ask.
    with matplotlib.rc_context({"svg.fonttype": "none", "pdf.fonttype": 42}):
        fig.savefig(path, dpi=dpi, facecolor="white")
    return path


def figure_pixels(fig: Figure, *, dpi: float = 100) -> np.ndarray:
    """`fig` rendered to an (H, W, 3) uint8 array: a frame of a GIF or a video."""
    fig.set_dpi(dpi)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
