"""The scene index: what replaces OccWorld's info pickles, as JSON and npz (no pickle anywhere).

A dataset folder holds ``index.json`` (scenes, frames, grid and conventions) and ``index.npz``
(per-scene arrays), next to the occupancy in the Occ3D layout::

    <root>/index.json
    <root>/index.npz
    <root>/gts/<scene>/<sample_token>/labels.npz      semantics, mask_lidar, mask_camera: (X, Y, Z) uint8

Per scene ``s`` (in scene order), ``index.npz`` holds (T frames, N boxes over all frames)::

    s{s}/rel_poses      (T, 2) float32   next frame's lidar origin in this frame's lidar frame, metres
    s{s}/commands       (T, 3) float32   one-hot [turn right, turn left, go straight] (VAD's rule)
    s{s}/ego2global     (T, 4, 4) float64
    s{s}/lidar2ego      (T, 4, 4) float64
    s{s}/box_offsets    (T + 1,) int64   boxes of frame t are rows box_offsets[t]:box_offsets[t+1]
    s{s}/boxes          (N, 7) float32   x, y, z (centre), length, width, height, yaw; lidar frame
    s{s}/box_classes    (N,) int64       Occ3D class id of each agent
    s{s}/box_fut_trajs  (N, 6, 2) float32  per-step offsets of the next 6 frames (0.5 s each), lidar frame
    s{s}/box_fut_masks  (N, 6) float32   1 where that future step exists
    s{s}/box_fut_yaws   (N, 6) float32   per-step heading change

Writes go to temporary files that are renamed into place, ``index.npz`` first: an interrupted write
leaves the previous index (or none), never half of one.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_write, sha256_file
from ..contract import FRAME_RATE_HZ, OCC3D_CLASS_NAMES, OCC3D_NUSCENES
from ..errors import InputError, MissingFileError, OccworldsError, PathTakenError
from .labels import LabelScheme, scheme_of_grid
from .occ3d import FRAME_KEYS, read_frame

__all__ = [
    "INDEX_FORMAT",
    "SceneIndex",
    "SceneIndexError",
    "SceneRecord",
    "empty_boxes",
    "locate_scene",
    "refuse_existing_index",
]

INDEX_FORMAT = "occworlds-scene-index"
INDEX_VERSION = 1
BOX_FIELDS = ("boxes", "box_classes", "box_fut_trajs", "box_fut_masks", "box_fut_yaws")
SCENE_ARRAYS = ("rel_poses", "commands", "ego2global", "lidar2ego", "box_offsets", *BOX_FIELDS)


class SceneIndexError(OccworldsError, ValueError):
    """A scene index that cannot be read or does not describe its files."""


def check_file_name(value: object, what: str) -> str:
    """`value` if it is one path component (no separator, not ``.`` or ``..``): scene names and frame
    tokens are joined into output paths, and must never lead out of the output folder."""
    if not isinstance(value, str) or not value or value in (".", "..") or any(c in value for c in "/\\\0"):
        raise SceneIndexError(
            f"{what} {value!r} is not a plain file name (one path component, no '/', '\\' or '..'): "
            "occworlds writes files named after it. Rename it in the index."
        )
    return value


def escapes(path: str) -> bool:
    """Whether a frame path is absolute or leads out of the index's folder (judged on the text, so a
    symlinked ``gts/`` inside the folder is fine)."""
    normal = os.path.normpath(path)
    return os.path.isabs(path) or normal == ".." or normal.startswith(".." + os.sep)


def empty_boxes(frames: int) -> dict[str, np.ndarray]:
    """Box arrays of a scene without agents."""
    return {
        "box_offsets": np.zeros(frames + 1, dtype=np.int64),
        "boxes": np.zeros((0, 7), np.float32),
        "box_classes": np.zeros(0, np.int64),
        "box_fut_trajs": np.zeros((0, 6, 2), np.float32),
        "box_fut_masks": np.zeros((0, 6), np.float32),
        "box_fut_yaws": np.zeros((0, 6), np.float32),
    }


@dataclass
class SceneRecord:
    """One scene: its frames in time order and their arrays."""

    name: str
    frames: list[dict[str, Any]]  # {"token", "path" (relative to the index folder), "timestamp"}
    arrays: dict[str, np.ndarray]
    token: str = ""
    info: dict[str, Any] = field(default_factory=dict)  # JSON notes on how the scene was made (a crop's layers)

    def __len__(self) -> int:
        return len(self.frames)

    def boxes_of(self, t: int) -> dict[str, np.ndarray]:
        """The box arrays of frame t."""
        lo, hi = self.arrays["box_offsets"][t], self.arrays["box_offsets"][t + 1]
        return {k: self.arrays[k][lo:hi] for k in BOX_FIELDS}


@dataclass
class SceneIndex:
    """Scenes, frames and conventions of a dataset in the Occ3D layout."""

    root: Path
    scenes: list[SceneRecord]
    dataset: str = "occ3d-nuscenes"
    grid: dict[str, Any] = field(
        default_factory=lambda: {
            "size": list(OCC3D_NUSCENES.grid_size),
            "voxel_size": OCC3D_NUSCENES.voxel_size,
            "range": list(OCC3D_NUSCENES.point_cloud_range),
            "num_classes": OCC3D_NUSCENES.num_classes,
            "free_class": OCC3D_NUSCENES.free_class,
            "class_names": list(OCC3D_CLASS_NAMES),
            "labels": "occ3d-nuscenes",
        }
    )
    frame_rate_hz: float = FRAME_RATE_HZ
    source: str = ""
    # Frame paths may be absolute or lead out of the index's folder only when the index says so (the
    # converters set it when given an occupancy root elsewhere); otherwise reading stays inside.
    external_frames: bool = False
    # False for frames indexed without their ego poses (``occworlds data index-frames``): good for
    # reconstruction and pictures; forecasting and world-model training refuse them.
    poses: bool = True
    # How the dataset was made from another, as JSON: a crop's layers and what it left out, a conversion's
    # source format and label mapping. Printed by `occworlds data check`.
    provenance: dict[str, Any] = field(default_factory=dict)

    def require_poses(self, what: str) -> None:
        """Raise unless the frames carry their ego poses, which `what` needs."""
        if not self.poses:
            raise SceneIndexError(
                f"The frames at {self.root} were indexed without ego poses (occworlds data index-frames), and "
                f"{what} needs them: index them from their source instead (occworlds data convert-infos or "
                "build-index)."
            )

    @property
    def grid_size(self) -> tuple[int, int, int]:
        return tuple(self.grid["size"])  # type: ignore[return-value]

    @property
    def labels(self) -> LabelScheme:
        """The label scheme of the frames (:mod:`occworlds.data.labels`)."""
        return scheme_of_grid(self.grid)

    @property
    def fields(self) -> tuple[str, ...]:
        """The per-voxel fields the frames carry beside labels and masks (``("flow",)`` for OpenOcc's)."""
        return tuple(self.grid.get("fields", {}))

    def read_frame(
        self, scene: SceneRecord, t: int, *, fields: bool | tuple[str, ...] = False, labels: bool = True
    ) -> dict[str, np.ndarray]:
        """Frame t of `scene`, checked against the index's grid and labels (:func:`~occworlds.data.read_frame`);
        with `fields`, its per-voxel fields too (True: all the index has; or those named); with
        ``labels=False``, the fields alone (where the labels and masks come from a frame cache)."""
        keys = (FRAME_KEYS if labels else ()) + (self.fields if fields is True else tuple(fields or ()))
        return read_frame(self.frame_path(scene, t), grid_size=self.grid_size, labels=self.labels, keys=keys)

    def scene(self, name: str) -> SceneRecord:
        for scene in self.scenes:
            if scene.name == name:
                return scene
        raise SceneIndexError(
            f"No scene {name!r} in the index at {self.root}; scenes: {[s.name for s in self.scenes][:10]}..."
        )

    # ---- files ------------------------------------------------------------------------------
    def save(self, root: str | Path | None = None) -> Path:
        """Write ``index.json`` and ``index.npz`` into `root` (default: the index's own root)."""
        root = Path(root or self.root)
        arrays = {}
        for s, scene in enumerate(self.scenes):
            self._check_scene(scene)
            self._check_paths(scene)
            for key in SCENE_ARRAYS:
                arrays[f"s{s}/{key}"] = scene.arrays[key]
        meta = {
            "format": INDEX_FORMAT,
            "version": INDEX_VERSION,
            "dataset": self.dataset,
            "source": self.source,
            "frame_rate_hz": self.frame_rate_hz,
            "external_frames": self.external_frames,
            "poses": self.poses,
            "provenance": self.provenance,
            "grid": self.grid,
            "conventions": {
                "voxel_grid": "ego frame: x forward, y left, z up (Occ3D)",
                "rel_poses_commands_boxes": "LIDAR_TOP frame: x right, y forward, z up (VAD / OccWorld)",
            },
            "scenes": [
                {"name": sc.name, "token": sc.token, "frames": sc.frames, **({"info": sc.info} if sc.info else {})}
                for sc in self.scenes
            ],
        }
        atomic_write(root / "index.npz", lambda tmp: _save_npz(tmp, arrays), suffix=".npz")
        # The two files are renamed one after the other: the json names the npz it goes with, so that a
        # write killed in between leaves a pair that loading refuses rather than mixes.
        meta["npz_sha256"] = sha256_file(root / "index.npz")
        atomic_write(root / "index.json", lambda tmp: tmp.write_text(json.dumps(meta, indent=1)))
        return root / "index.json"

    @classmethod
    def load(cls, path: str | Path) -> SceneIndex:
        """Read an index from its folder or its ``index.json``; errors name the file and the problem."""
        path = Path(path)
        meta_path = path / "index.json" if path.is_dir() else path
        root = meta_path.parent
        if not meta_path.is_file():
            raise SceneIndexError(
                f"No scene index at {meta_path}. Create one with `occworlds data synth`, "
                "`occworlds data convert-infos` or `occworlds data build-index`."
            )
        meta = _read_meta(meta_path)
        entries = _scene_entries(meta, meta_path)
        npz_path = root / "index.npz"
        arrays = _read_arrays(npz_path, meta, meta_path)
        index = cls(
            root=root,
            scenes=[],
            dataset=meta.get("dataset", ""),
            grid=meta["grid"],
            frame_rate_hz=meta.get("frame_rate_hz", FRAME_RATE_HZ),
            source=meta.get("source", ""),
            external_frames=bool(meta.get("external_frames", False)),
            poses=bool(meta.get("poses", True)),
            provenance=meta.get("provenance") or {},
        )
        try:
            index.labels  # noqa: B018  (a named scheme must be known, and agree with the class count)
        except ValueError as error:
            raise SceneIndexError(f"{meta_path}: {error}") from None
        for s, entry in enumerate(entries):
            missing = [k for k in SCENE_ARRAYS if f"s{s}/{k}" not in arrays]
            if missing:
                raise SceneIndexError(f"{npz_path} lacks {missing} for scene {entry['name']!r}.")
            scene = SceneRecord(
                entry["name"],
                entry["frames"],
                {k: arrays[f"s{s}/{k}"] for k in SCENE_ARRAYS},
                entry.get("token", ""),
                entry.get("info", {}),
            )
            try:
                cls._check_scene(scene)
                index._check_paths(scene)
            except SceneIndexError as error:
                raise SceneIndexError(f"{meta_path}: {error}") from None
            index.scenes.append(scene)
        return index

    def frame_path(self, scene: SceneRecord, t: int) -> Path:
        path = Path(scene.frames[t]["path"])
        return path if path.is_absolute() else self.root / path

    def missing_files(self) -> list[Path]:
        """Occupancy files that the index names but that do not exist."""
        return [
            self.frame_path(sc, t) for sc in self.scenes for t in range(len(sc)) if not self.frame_path(sc, t).is_file()
        ]

    # ---- checks -----------------------------------------------------------------------------
    def _check_paths(self, scene: SceneRecord) -> None:
        """Names that become output paths are plain file names; frames stay inside the index's folder."""
        check_file_name(scene.name, "scene name")
        for t, frame in enumerate(scene.frames):
            check_file_name(frame["token"], f"scene {scene.name!r}: frame {t}'s token")
            if not self.external_frames and escapes(frame["path"]):
                raise SceneIndexError(
                    f"scene {scene.name!r}: frame {t}'s path {frame['path']!r} leads out of the index's folder. "
                    'Link the occupancy folder into it, or set "external_frames": true in index.json if that '
                    "is intended."
                )

    @staticmethod
    def _check_scene(scene: SceneRecord) -> None:
        T = len(scene.frames)
        a = scene.arrays
        expected = {
            "rel_poses": (T, 2),
            "commands": (T, 3),
            "ego2global": (T, 4, 4),
            "lidar2ego": (T, 4, 4),
            "box_offsets": (T + 1,),
        }
        for key, shape in expected.items():
            if key not in a or tuple(a[key].shape) != shape:
                got = None if key not in a else tuple(a[key].shape)
                raise SceneIndexError(f"scene {scene.name!r}: {key} must have shape {shape}, got {got}.")
        commands = a["commands"]
        not_one_hot = ~(np.isin(commands, (0, 1)).all(-1) & (commands.sum(-1) == 1))  # (T,)
        if not_one_hot.any():
            t = int(np.argmax(not_one_hot))
            raise SceneIndexError(
                f"scene {scene.name!r}: commands must be one-hot [right, left, straight] per frame; frame {t} "
                f"has {commands[t].tolist()}."
            )
        offsets = a["box_offsets"]
        boxes = len(a["boxes"]) if "boxes" in a else 0
        if offsets[0] != 0 or (np.diff(offsets) < 0).any() or offsets[-1] != boxes:
            raise SceneIndexError(
                f"scene {scene.name!r}: box_offsets must rise from 0 to the number of boxes ({boxes}), "
                f"got {offsets[0]} .. {offsets[-1]}."
            )
        for key in BOX_FIELDS:
            if key in a and len(a[key]) != boxes:
                raise SceneIndexError(f"scene {scene.name!r}: {key} has {len(a[key])} rows for {boxes} boxes.")
        poses = a["rel_poses"]
        if not np.isfinite(poses).all() or not np.isfinite(a["ego2global"]).all():
            raise SceneIndexError(f"scene {scene.name!r}: NaN or inf in its poses.")
        step = np.linalg.norm(poses, axis=-1).max(initial=0.0)
        if step > 25.0:  # 50 m/s between 2 Hz frames
            raise SceneIndexError(
                f"scene {scene.name!r}: an ego step of {step:.1f} m in 0.5 s is absurd; check the poses."
            )


def refuse_existing_index(folder: str | Path, overwrite: bool) -> None:
    """Raise a ``FileExistsError`` if `folder` already holds an index and `overwrite` is not given: a new
    index over it would lose its poses, commands and boxes."""
    existing = Path(folder) / "index.json"
    if existing.is_file() and not overwrite:
        raise PathTakenError(
            f"{existing} exists: writing a new index there would replace it (its poses, commands and boxes with it). "
            "Write into another folder (--out), or pass --overwrite (overwrite=True) to replace it."
        )


def _read_meta(meta_path: Path) -> dict[str, Any]:
    """index.json, checked to be an occworlds index of a version this one reads."""
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise SceneIndexError(
            f"{meta_path} is not valid JSON ({error}); the index is corrupt, regenerate it."
        ) from error
    if not isinstance(meta, dict) or meta.get("format") != INDEX_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise SceneIndexError(f"{meta_path} is not an occworlds scene index (format {found!r}).")
    if meta.get("version", 0) > INDEX_VERSION:
        raise SceneIndexError(
            f"{meta_path} has index version {meta['version']}, newer than this occworlds reads "
            f"({INDEX_VERSION}). Upgrade occworlds."
        )
    return meta


def _read_arrays(npz_path: Path, meta: dict[str, Any], meta_path: Path) -> dict[str, np.ndarray]:
    """index.npz's arrays, checked against the sha256 that index.json records of it."""
    if "npz_sha256" in meta and npz_path.is_file() and sha256_file(npz_path) != meta["npz_sha256"]:
        raise SceneIndexError(
            f"{npz_path} is not the one {meta_path.name} was written with: a write of the index was interrupted, "
            "or one of the two files was copied over. Regenerate the index."
        )
    try:
        with np.load(npz_path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError as error:
        raise SceneIndexError(f"{npz_path} is missing: the index at {npz_path.parent} is incomplete.") from error
    except (ValueError, OSError, EOFError) as error:
        raise SceneIndexError(f"{npz_path} cannot be read ({error}); the index is corrupt, regenerate it.") from error
    return arrays


def _scene_entries(meta: dict[str, Any], meta_path: Path) -> list[dict[str, Any]]:
    """The scene entries of an index.json, checked for the fields the loader reads."""
    missing = [key for key in ("grid", "scenes") if key not in meta]
    if missing:
        raise SceneIndexError(f"{meta_path} lacks {missing}: the index is incomplete, regenerate it.")
    grid = meta["grid"]
    if not isinstance(grid, dict) or not {"size", "num_classes", "free_class"} <= set(grid):
        raise SceneIndexError(f"{meta_path}: 'grid' must hold size, num_classes and free_class, got {grid!r:.80}.")
    if not isinstance(meta["scenes"], list):
        raise SceneIndexError(f"{meta_path}: 'scenes' must be a list, got {type(meta['scenes']).__name__}.")
    for s, entry in enumerate(meta["scenes"]):
        if not isinstance(entry, dict) or "name" not in entry or not isinstance(entry.get("frames"), list):
            raise SceneIndexError(f"{meta_path}: scene {s} must be an object with 'name' and a 'frames' list.")
        for t, frame in enumerate(entry["frames"]):
            if not isinstance(frame, dict) or not {"path", "token"} <= set(frame):
                raise SceneIndexError(
                    f"{meta_path}: scene {entry['name']!r}, frame {t} must be an object with 'path' and 'token'."
                )
    return meta["scenes"]


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def locate_scene(path: str | Path) -> tuple[SceneIndex, int]:
    """(index, scene number) for a dataset folder (its first scene) or a ``<dataset>/gts/<scene>`` folder."""
    path = Path(path)
    if (path / "index.json").is_file():
        return SceneIndex.load(path), 0
    for root in path.parents:
        if (root / "index.json").is_file():
            index = SceneIndex.load(root)
            names = [s.name for s in index.scenes]
            if path.name not in names:
                raise InputError(f"{path}: the index at {root} has no scene {path.name!r} (it has {names[:5]}...).")
            return index, names.index(path.name)
    raise MissingFileError(
        f"{path} is neither a dataset folder (with index.json) nor a scene folder inside one. "
        "Make one with `occworlds data synth` or `occworlds data convert-infos`."
    )
