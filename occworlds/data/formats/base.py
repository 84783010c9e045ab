"""What a source format is to the converter, and the conversion itself: from a folder of that format to
the library's index and Occ3D-layout frames.

A format (:class:`OccupancyFormat`) says where its frames are (``find``: the frames of each scene in
time order), how to read one into the library's layout (``read``: dense ``(X, Y, Z)`` labels in its own
scheme, masks where it has them, per-voxel fields such as flow, all on ego axes: x forward, y left),
its grid, frame rate and label scheme, and whether its files hold the ego pose. :func:`convert_format`
does the rest for every format alike: every ``stride``-th frame, the source's "no label" voxels made
free and unobserved, labels mapped to another scheme if asked, the frames written, and the poses taken
from the files, from another index (``poses_from``: matched by frame token, lidar token or timestamp),
or marked absent.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from ..._io import atomic_folder, check_output
from ...errors import InputError, MissingFileError
from ..geometry import NUSCENES_LIDAR_AXES, ego_motion, invert
from ..index import BOX_FIELDS, SceneIndex, SceneIndexError, SceneRecord, empty_boxes
from ..labels import LabelError, LabelScheme, check_labels, describe_mapping, get_scheme, remap_frame, same_labels
from ..occ3d import FIELDS, OccupancyFileError, write_frame

__all__ = ["OccupancyFormat", "SourceFrame", "convert_format", "placeholder_poses"]

TARGET_RATE_HZ = 2.0  # the rate of nuScenes key frames, which every world model here is trained at


@dataclass(frozen=True)
class SourceFrame:
    """One frame of a source dataset: its scene, token, file and time (microseconds; 0 where unknown)."""

    scene: str
    token: str
    path: Path
    timestamp: int = 0


@dataclass(frozen=True)
class OccupancyFormat:
    """A public occupancy format, as :func:`convert_format` reads it (see the module docstring)."""

    name: str
    title: str
    labels: str  # its label scheme (occworlds.data.labels)
    layout: str  # where its files are, for messages and the docs
    grid_size: tuple[int, int, int]
    voxel_size: float
    point_cloud_range: tuple[float, float, float, float, float, float]
    find: Callable[[Path], list[SourceFrame]]
    read: Callable[[Path], dict[str, np.ndarray]]
    frame_rate_hz: float | Callable[[Path], float] = TARGET_RATE_HZ  # or from the folder (UniOcc's "-10Hz-")
    masks: tuple[str, ...] = ("lidar", "camera")  # the visibility masks its files hold
    fields: dict[str, dict[str, Any]] = field(default_factory=dict)  # per-voxel fields: {"flow": {...}}
    pose: Callable[[Path], np.ndarray] | None = None  # a frame's ego2global, where the files hold it
    lidar_centred: bool = False  # the grid is centred on the lidar, not the ego (SurroundOcc, OpenOccupancy)
    order_known: bool = True  # whether file names give the time order (OpenOccupancy's do not)

    @property
    def scheme(self) -> LabelScheme:
        return get_scheme(self.labels)

    def rate(self, source: Path) -> float:
        return self.frame_rate_hz(source) if callable(self.frame_rate_hz) else self.frame_rate_hz

    def grid_entry(self, scheme: LabelScheme, fields: dict[str, Any]) -> dict[str, Any]:
        return {
            "size": list(self.grid_size),
            "voxel_size": self.voxel_size,
            "range": list(self.point_cloud_range),
            **scheme.grid_entry(),
            "masks": list(self.masks),
            **({"fields": fields} if fields else {}),
            "origin": "lidar" if self.lidar_centred else "ego",
        }


def placeholder_poses(frames: int) -> dict[str, np.ndarray]:
    """The arrays of a scene whose poses are unknown (an index with ``poses=False``): the ego standing still."""
    return {
        "rel_poses": np.zeros((frames, 2), np.float32),
        "commands": np.tile(np.eye(3, dtype=np.float32)[2], (frames, 1)),  # go straight: a placeholder
        "ego2global": np.tile(np.eye(4), (frames, 1, 1)),
        "lidar2ego": np.tile(NUSCENES_LIDAR_AXES, (frames, 1, 1)),
        **empty_boxes(frames),
    }


def _poses_of(ego2global: np.ndarray) -> dict[str, np.ndarray]:
    """A scene's arrays from the ego poses alone: the lidar frame taken at the ego with nuScenes' axes."""
    lidar2ego = np.tile(NUSCENES_LIDAR_AXES, (len(ego2global), 1, 1))
    rel_poses, commands = ego_motion(ego2global @ lidar2ego)
    return {"rel_poses": rel_poses, "commands": commands, "ego2global": ego2global, "lidar2ego": lidar2ego}


def _match_poses(
    scenes: dict[str, list[SourceFrame]], poses: SceneIndex, lidar_centred: bool
) -> tuple[list[tuple[str, list[SourceFrame], dict[str, np.ndarray], str]], list[SourceFrame]]:
    """The converted scenes rebuilt on the scenes of `poses`: each frame matched by its token, a lidar
    token or its timestamp, in the pose index's order; and the frames that matched none."""
    where: dict[Any, tuple[int, int]] = {}
    for s, scene in enumerate(poses.scenes):
        for t, frame in enumerate(scene.frames):
            for key in (frame.get("timestamp"), frame.get("lidar_token"), frame["token"]):
                if key:
                    where[key] = (s, t)
    matched: dict[int, list[tuple[int, SourceFrame]]] = defaultdict(list)
    unmatched = []
    for frame in (f for frames in scenes.values() for f in frames):
        hit = where.get(frame.token) or where.get(frame.timestamp or None)
        if hit is None:
            unmatched.append(frame)
        else:
            matched[hit[0]].append((hit[1], frame))
    out = []
    for s, rows in sorted(matched.items()):
        rows.sort(key=lambda row: row[0])
        scene, ts = poses.scenes[s], [t for t, _ in rows]
        a = scene.arrays
        ego2global, lidar2ego = a["ego2global"][ts], a["lidar2ego"][ts]
        if lidar_centred:  # the grid's frame: the lidar's position with ego axes (x forward, y left)
            ego2global = ego2global @ lidar2ego @ invert(NUSCENES_LIDAR_AXES)
            lidar2ego = np.tile(NUSCENES_LIDAR_AXES, (len(ts), 1, 1))
        if ts == list(range(len(scene))):
            rel_poses, commands = a["rel_poses"], a["commands"]  # every frame: the source's own steps
        else:
            rel_poses, commands = ego_motion(ego2global @ lidar2ego)
        boxes = [scene.boxes_of(t) for t in ts]
        arrays = {
            "rel_poses": rel_poses,
            "commands": commands,
            "ego2global": ego2global,
            "lidar2ego": lidar2ego,
            "box_offsets": np.concatenate([[0], np.cumsum([len(b["boxes"]) for b in boxes])]).astype(np.int64),
            **{k: np.concatenate([b[k] for b in boxes]) for k in BOX_FIELDS},
        }
        out.append((scene.name, [f for _, f in rows], arrays, scene.token))
    return out, unmatched


def _read_checked(fmt: OccupancyFormat, path: Path) -> dict[str, np.ndarray]:
    """One frame of `fmt`, its grid and labels checked against the format's."""
    data = fmt.read(path)
    if data["semantics"].shape != tuple(fmt.grid_size):
        raise OccupancyFileError(
            f"{path}: a grid of {data['semantics'].shape}, where {fmt.title}'s is {fmt.grid_size} "
            f"({fmt.layout}); convert only those files, or name the right format (--from)."
        )
    try:
        check_labels(data["semantics"], fmt.scheme, str(path))
    except LabelError as error:
        raise OccupancyFileError(f"{error} (read as {fmt.title}: {fmt.layout})") from None
    return data


def _frame_path(scene: str, frame: SourceFrame) -> Path:
    return Path("gts") / scene / frame.token / "labels.npz"


def _scene_arrays(fmt: OccupancyFormat, frames: list[SourceFrame]) -> dict[str, np.ndarray]:
    """A converted scene's arrays without a pose index: from the ego poses its files hold, or placeholders."""
    if fmt.pose is None:
        return placeholder_poses(len(frames))
    return {**empty_boxes(len(frames)), **_poses_of(np.stack([fmt.pose(f.path) for f in frames]))}


def _scenes_of(
    fmt: OccupancyFormat, source: Path, stride: int, poses_from: SceneIndex | str | Path | None
) -> tuple[
    list[tuple[str, list[SourceFrame], dict[str, np.ndarray] | None, str, SceneIndex | None]], list[SourceFrame]
]:
    """The scenes to convert, every `stride`-th frame of each: (name, frames, arrays or None, token, the pose
    index), rebuilt on the scenes of `poses_from` where it is given; and the frames it does not hold."""
    found = fmt.find(source)
    if not found:
        raise OccupancyFileError(f"{source} holds no {fmt.title} frames ({fmt.layout}).")
    scenes: dict[str, list[SourceFrame]] = defaultdict(list)
    for frame in found:
        scenes[frame.scene].append(frame)
    scenes = {name: frames[::stride] for name, frames in scenes.items()}
    if poses_from is None:
        return [(name, frames, None, "", None) for name, frames in scenes.items()], []
    poses = poses_from if isinstance(poses_from, SceneIndex) else SceneIndex.load(poses_from)
    built, unmatched = _match_poses(scenes, poses, fmt.lidar_centred)
    if not built:
        raise SceneIndexError(
            f"None of the {len(found)} frames of {source} is in {poses.root} (by token, lidar token or timestamp): "
            "index the same frames' poses, e.g. with occworlds data convert-infos."
        )
    return [(*scene, poses) for scene in built], unmatched


def convert_format(
    fmt: OccupancyFormat,
    source: str | Path,
    out: str | Path,
    *,
    labels: str | LabelScheme | None = None,
    stride: int | None = None,
    poses_from: SceneIndex | str | Path | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> SceneIndex:
    """Convert the `fmt` dataset at `source` (a folder, or one file) into an index and frames in `out`.

    `labels` maps the classes onto another scheme (default: the format's own); `stride` keeps every
    stride-th frame (default: what brings the source to 2 Hz, 5 for Occ3D-Waymo's 10 Hz); `poses_from`
    is an index of the same frames with their poses (``data convert-infos`` or ``build-index``), for the
    formats whose files hold none. `out` must not be, hold or lie inside `source`; it is replaced whole
    where it exists only with `overwrite` (the dataset is written beside it and renamed into place).
    """
    source, out = Path(source), Path(out)
    if not source.exists():
        raise MissingFileError(f"{source}: no such file or folder ({fmt.title}: {fmt.layout}).")
    check_output(out, [source], overwrite=overwrite)
    native = fmt.scheme
    target = native if labels is None else get_scheme(labels)
    rate = fmt.rate(source)
    stride = stride if stride is not None else max(1, round(rate / TARGET_RATE_HZ))
    if stride < 1:
        raise InputError(f"stride keeps every stride-th frame: it must be >= 1, got {stride}.")
    built, unmatched = _scenes_of(fmt, source, stride, poses_from)
    pose_index = None if poses_from is None else built[0][4]
    components = {}  # field -> its component count, seen in the frames
    dropped = np.zeros(native.num_classes, np.int64)
    records = []
    with atomic_folder(out) as tmp:  # a conversion killed half-way leaves the old dataset (or none)
        bar = tqdm(total=sum(len(s[1]) for s in built), desc=f"converting {fmt.title}", disable=not progress)
        for name, frames, arrays, token, _ in built:
            entries = []
            for frame in frames:
                data, ignored = remap_frame(_read_checked(fmt, frame.path), native, target)  # "no label": unobserved
                dropped += ignored
                components.update({k: data[k].shape[3] if FIELDS[k].vector else 1 for k in FIELDS if k in data})
                keys = ("semantics", "mask_lidar", "mask_camera")
                digest = write_frame(tmp / _frame_path(name, frame), *(data[k] for k in keys), flow=data.get("flow"))
                path = str(_frame_path(name, frame))
                entries.append({"token": frame.token, "path": path, "timestamp": frame.timestamp, "sha256": digest})
                bar.update()
            records.append(SceneRecord(name, entries, arrays or _scene_arrays(fmt, frames), token))
        bar.close()
        made = {"from": fmt.name, "path": str(source), "stride": stride, "frame_rate_hz": rate}
        if pose_index is not None:
            made["poses"] = f"from {pose_index.root}"
        else:
            made["poses"] = "from the files" if fmt.pose else "none in the files"
            if not fmt.order_known:
                made["order"] = "the files' names, not time: --poses-from orders the frames"
        made["unmatched_frames"] = [str(f.path) for f in unmatched[:10]] + (["..."] if len(unmatched) > 10 else [])
        if not same_labels(native, target):
            made["labels"] = describe_mapping(native, target)
            made["ignored"] = {native.class_names[c]: int(n) for c, n in enumerate(dropped) if n}
        fields = {k: {**fmt.fields[k], "components": c} for k, c in components.items()}
        index = SceneIndex(
            root=out,
            scenes=records,
            dataset=fmt.name,
            grid=fmt.grid_entry(target, fields),
            frame_rate_hz=rate / stride,
            source=f"{fmt.title} at {source}" + (f", every {stride}th frame" if stride > 1 else ""),
            poses=pose_index is not None or fmt.pose is not None,
            provenance={"convert": made},
        )
        index.save(tmp)
    return index
