"""``occworlds viz`` and ``occworlds view``: pictures and the 3D viewer of whatever occupancy is on disk."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..contract import FRAME_RATE_HZ
from ..data import SceneIndex, locate_scene, read_frame
from ..data.formats import read_source_frame
from ..data.labels import OCC3D_NUSCENES, LabelScheme, remap_frame
from ..errors import InputError, MissingExtraError
from .figures import (
    FIGURE_FORMATS,
    Column,
    Drawing,
    figure_pixels,
    figure_rows,
    forecast_figure,
    present_classes,
    save_figure,
    scene_figure,
    voxels_figure,
)
from .video import save_animation
from .viewer import ViewerTime, write_viewer

__all__ = ["OnDisk", "draw_forecast", "read_path", "render_path", "view_path"]

logger = logging.getLogger(__name__)
ANIMATION_DPI = 100


def _drawn(semantics: np.ndarray, scheme: LabelScheme) -> np.ndarray:
    """The Occ3D-nuScenes ids that the palettes colour, for labels of any scheme."""
    return remap_frame({"semantics": semantics}, scheme, OCC3D_NUSCENES)[0]["semantics"]


def _seconds(step: int) -> str:
    return f"{step / FRAME_RATE_HZ:+g} s"


@dataclass
class OnDisk:
    """Occupancy read from a path: a frame, a scene, or a forecast with its history (and its truth when
    the dataset it names is still there). Times are steps at 2 Hz from the present (the last observed)."""

    name: str
    observed: list[np.ndarray]  # the frames up to the present, the present last
    forecast: list[np.ndarray] = field(default_factory=list)
    truth: list[np.ndarray] | None = None  # one per forecast frame
    drawing: Drawing = field(default_factory=Drawing)
    kind: str = "scene"  # "frame", "scene" or "forecast"

    def viewer_times(self) -> list[ViewerTime]:
        if self.kind == "scene":  # a recording: its own clock, from its first frame
            return [ViewerTime(f"t = {t / FRAME_RATE_HZ:g} s", truth=f, step=t) for t, f in enumerate(self.observed)]
        history = len(self.observed) - 1
        times = [
            ViewerTime("now" if t == history else f"observed {_seconds(t - history)}", truth=f, step=t - history)
            for t, f in enumerate(self.observed)
        ]
        for s, frame in enumerate(self.forecast, 1):
            truth = None if self.truth is None else self.truth[s - 1]
            times.append(ViewerTime(f"forecast {_seconds(s)}", truth=truth, forecast=frame, step=s))
        return times


def read_path(path: str | Path) -> OnDisk:
    """Read what `path` holds: a frame file of any known format (``labels.npz``, OpenOcc's, Waymo's, a
    SurroundOcc ``.npy``...), a folder written by ``occworlds forecast``, or a dataset folder (its first
    scene) or a scene folder inside one."""
    path = Path(path)
    if path.suffix in (".npz", ".npy"):
        arrays, fmt, scheme = read_source_frame(path)
        name = path.parent.name if path.stem == "labels" and path.parent.name else path.stem  # <token>/labels.npz
        return OnDisk(name, [_drawn(arrays["semantics"], scheme)], drawing=Drawing(fmt.voxel_size), kind="frame")
    if (path / "trajectory.json").is_file():
        return _read_forecast(path)
    index, s = locate_scene(path)
    scene = index.scenes[s]
    frames = [_drawn(index.read_frame(scene, t)["semantics"], index.labels) for t in range(len(scene))]
    return OnDisk(scene.name, frames, drawing=Drawing(index.grid["voxel_size"], scene.arrays["lidar2ego"][0]))


def _read_forecast(path: Path) -> OnDisk:
    meta = json.loads((path / "trajectory.json").read_text())
    forecast = [read_frame(path / f["path"], grid_size=None)["semantics"] for f in meta["forecast"]]
    trajectories = {"planned": np.asarray(meta["planned"])}
    if meta["ground_truth"] is not None:
        trajectories["ground truth"] = np.asarray(meta["ground_truth"])
    dataset = Path(meta["dataset"])
    if not (dataset / "index.json").is_file():  # without the dataset: no history, no truth
        return OnDisk(meta["scene"], [], forecast, drawing=Drawing(trajectories=trajectories), kind="forecast")
    index = SceneIndex.load(dataset)
    scene = index.scene(meta["scene"])
    tokens = {f["token"]: t for t, f in enumerate(scene.frames)}

    def frame(t: int) -> np.ndarray:
        return _drawn(index.read_frame(scene, t)["semantics"], index.labels)

    future = [tokens.get(f["token"]) for f in meta["forecast"]]
    present = tokens[meta["observed"][-1]]
    drawing = Drawing(index.grid["voxel_size"], scene.arrays["lidar2ego"][present], trajectories)
    return OnDisk(
        meta["scene"],
        [frame(tokens[token]) for token in meta["observed"]],
        forecast,
        [frame(t) for t in future] if None not in future else None,
        drawing,
        kind="forecast",
    )


def draw_forecast(
    out: Path, shown: OnDisk, *, suffix: str = ".png", dpi: float = 150, video: bool = True, view: bool = True
) -> list[Path]:
    """The pictures of one forecast into the folder `out`: ``panel`` (the truth, the forecast and the errors
    at 1, 2 and 3 s, the present first), ``voxels`` (3D views of the last frame) as `suffix` (.png, .svg,
    .pdf), ``forecast.gif`` and ``forecast.mp4`` (every step), and ``view.html`` (the 3D viewer)."""
    if suffix not in FIGURE_FORMATS:
        raise InputError(f"--format {suffix.lstrip('.')}: figures are written as one of {FIGURE_FORMATS}.")
    forecast, truth, drawing = shown.forecast, shown.truth, shown.drawing
    steps = [s for s in (2, 4, 6) if s <= len(forecast)] or list(range(1, len(forecast) + 1))
    columns = [Column(_seconds(s), None if truth is None else truth[s - 1], forecast[s - 1], s) for s in steps]
    if shown.observed:
        now = shown.observed[-1]
        columns.insert(0, Column("now (last observed)", now, None) if truth is not None else Column("now", None, now))
    out.mkdir(parents=True, exist_ok=True)
    written = [save_figure(forecast_figure(columns, drawing), out / f"panel{suffix}", dpi=dpi)]
    last = _seconds(len(forecast))
    cubes = [("truth " + last, truth[-1])] if truth is not None else []
    written.append(
        save_figure(
            voxels_figure([*cubes, ("forecast " + last, forecast[-1])], drawing), out / f"voxels{suffix}", dpi=dpi
        )
    )
    written += _animations(out / "forecast", _animation_columns(shown), drawing, video=video)
    if view:
        written.append(_write_view(out / "view.html", shown))
    return written


def _animation_columns(shown: OnDisk) -> list[Column]:
    """A column per step of the animation: the observed frames (in the truth row, or the forecast row
    when there is no truth), then the forecast."""
    history, truth = len(shown.observed) - 1, shown.truth
    columns = [
        Column(f"observed {_seconds(t - history)}", f, None)
        if truth is not None or not shown.forecast
        else Column(f"observed {_seconds(t - history)}", None, f)
        for t, f in enumerate(shown.observed)
    ]
    columns += [
        Column(_seconds(s), None if truth is None else truth[s - 1], f, s) for s, f in enumerate(shown.forecast, 1)
    ]
    return columns


def _animations(stem: Path, columns: list[Column], drawing: Drawing, *, video: bool) -> list[Path]:
    """``<stem>.gif`` and (with `video`, where imageio-ffmpeg is installed) ``<stem>.mp4``: a frame per column,
    every frame with the rows of the whole animation, so that all share one size."""
    rows = figure_rows(columns)  # those of the whole animation, in every frame
    classes = present_classes([f for c in columns for f in (c.truth, c.forecast) if f is not None], drawing.free_class)
    frames = [
        figure_pixels(forecast_figure([c], drawing, rows=rows, classes=classes), dpi=ANIMATION_DPI) for c in columns
    ]
    written = [save_animation(frames, stem.with_suffix(".gif"))]
    if video:
        try:
            written.append(save_animation(frames, stem.with_suffix(".mp4")))
        except MissingExtraError as error:
            logger.warning("%s", error)
    return written


def _write_view(path: Path, shown: OnDisk) -> Path:
    """The 3D viewer of `shown` at `path`."""
    kind = {"frame": "a frame", "scene": "a scene", "forecast": "a forecast"}[shown.kind]
    d = shown.drawing
    return write_viewer(
        path,
        shown.viewer_times(),
        title=f"{shown.name}: {kind}",
        voxel_size=d.voxel_size,
        trajectories=d.trajectories,
        lidar2ego=d.lidar2ego,
        free_class=d.free_class,
    )


def _target(path: Path, out: str | Path | None, shown: OnDisk, suffix: str) -> Path:
    """Where the pictures of `path` go: a file for a frame (`out` when it names one), else a folder."""
    if shown.kind == "frame":
        if out is not None and Path(out).suffix:
            if Path(out).suffix not in FIGURE_FORMATS:
                raise InputError(f"--out {out}: a frame is drawn into a {', '.join(FIGURE_FORMATS)} file or a folder.")
            return Path(out)
        return path.with_suffix(suffix) if out is None else Path(out) / f"{shown.name}{suffix}"
    if out is not None and Path(out).suffix:
        raise InputError(
            f"--out {out}: a forecast or a scene is drawn into a folder (it writes several files); give a folder."
        )
    if out is not None:
        return Path(out)
    return path if shown.kind == "forecast" else Path.cwd() / f"{shown.name}-viz"


def render_path(
    path: str | Path, out: str | Path | None = None, *, suffix: str = ".png", dpi: float = 150, video: bool = True
) -> list[Path]:
    """Draw `path` (see :func:`read_path`) and return the files written:

    - a frame: its sheet (bird's-eye view, 3D view, side and front cuts), into `out` when it names a
      file, else into the folder `out` as ``<name>.png`` (default: ``PATH.png`` beside it);
    - a forecast folder: :func:`draw_forecast`'s pictures, into `out` (default: the folder itself);
    - a dataset or scene: its animation (``<scene>.gif``, ``.mp4``) and the sheet of its first frame
      (into `out`, default ``./<scene>-viz``).
    """
    path = Path(path)
    shown = read_path(path)
    target = _target(path, out, shown, suffix)
    if shown.kind == "frame":
        return [save_figure(scene_figure(shown.observed[0], shown.drawing), target, dpi=dpi)]
    if shown.kind == "forecast":
        return draw_forecast(target, shown, suffix=suffix, dpi=dpi, video=video, view=False)
    target.mkdir(parents=True, exist_ok=True)
    columns = [Column(f"t = {t / FRAME_RATE_HZ:g} s", f, None) for t, f in enumerate(shown.observed)]
    written = _animations(target / shown.name, columns, shown.drawing, video=video)
    sheet = scene_figure(shown.observed[0], shown.drawing)
    return [*written, save_figure(sheet, target / f"{shown.name}-frame0{suffix}", dpi=dpi)]


def view_path(path: str | Path, out: str | Path | None = None) -> Path:
    """Write the 3D viewer of `path` (see :func:`read_path`): to `out` (default: ``PATH.html`` beside a
    frame, ``view.html`` in a forecast folder, ``./<scene>.html`` for a dataset or scene)."""
    path = Path(path)
    shown = read_path(path)
    if out is None:
        out = {"frame": path.with_suffix(".html"), "forecast": path / "view.html"}.get(
            shown.kind, Path.cwd() / f"{shown.name}.html"
        )
    return _write_view(Path(out), shown)
