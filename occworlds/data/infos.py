"""Converting OccWorld / VAD info pickles into a safe scene index, without ever running their code.

``pickle.load`` executes whatever a file tells it to. :class:`RestrictedUnpickler` resolves only the
globals that plain data needs (numpy's array and dtype reconstruction, a few builtin containers) and
refuses every other one, so a ``__reduce__`` payload fails before it can run.

Two layouts are understood:

- OccWorld's ``nuscenes_infos_{train,val}_temporal_v3_scene.pkl``: ``{"infos": {scene_name: [frame, ...]}}``
  with ``gt_ego_fut_trajs`` and ``pose_mode`` per frame;
- VAD / mmdet3d style: ``{"infos": [frame, ...], "metadata": ...}`` with ``scene_token``,
  ``gt_ego_fut_cmd`` and ``occ_path``, grouped into scenes and ordered by timestamp.
"""

from __future__ import annotations

import pickle
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, MissingFileError, OccworldsError
from .geometry import FUTURE_STEPS, ego_motion, pose_matrix
from .index import SceneIndex, SceneRecord, empty_boxes, escapes, refuse_existing_index

__all__ = [
    "ALLOWED_GLOBALS",
    "RestrictedUnpickler",
    "UnsafePickleError",
    "convert_infos",
    "index_from_infos",
    "load_infos",
    "scenes_of",
]

ALLOWED_GLOBALS = frozenset(
    {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("collections", "OrderedDict"),
        ("builtins", "set"),
        ("builtins", "frozenset"),
        ("builtins", "complex"),
    }
)

# nuScenes detection names (VAD's gt_names) -> Occ3D class ids.
DETECTION_TO_OCC3D = {
    "barrier": 1,
    "bicycle": 2,
    "bus": 3,
    "car": 4,
    "construction_vehicle": 5,
    "motorcycle": 6,
    "pedestrian": 7,
    "traffic_cone": 8,
    "trailer": 9,
    "truck": 10,
}


class UnsafePickleError(OccworldsError, pickle.UnpicklingError):
    """A pickle that asks for something other than plain data."""


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that admits only :data:`ALLOWED_GLOBALS` (numpy arrays and builtin containers)."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise UnsafePickleError(
            f"refused to load {module}.{name}: an info file may hold only builtin data and numpy arrays, and "
            f"this one asks to call {module}.{name} while loading (a pickle can run arbitrary code that way). "
            "Nothing was executed. If you trust the file, convert it to plain data in a sandbox."
        )


def load_infos(path: str | Path) -> Any:
    """Read an info pickle with :class:`RestrictedUnpickler`; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{path}: no such info file.")
    with open(path, "rb") as f:
        try:
            return RestrictedUnpickler(f).load()
        except UnsafePickleError as error:
            raise UnsafePickleError(f"{path}: {error}") from None
        except (EOFError, pickle.UnpicklingError, ValueError, IndexError) as error:
            raise InputError(f"{path}: truncated or corrupt pickle ({type(error).__name__}: {error}).") from error


def scenes_of(infos: Any) -> list[tuple[str, str, list[dict[str, Any]]]]:
    """(name, token, frames in time order) per scene, for either layout."""
    if not isinstance(infos, dict) or "infos" not in infos:
        raise InputError("An info file is a dict with an 'infos' entry (OccWorld's or VAD's layout).")
    body = infos["infos"]
    if isinstance(body, dict):  # OccWorld: {scene_name: [frames]}
        return [
            (name, frames[0].get("scene_token", "") if frames else "", list(frames)) for name, frames in body.items()
        ]
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for frame in body:
        groups[frame.get("scene_token", "")].append(frame)
    scenes = []
    for token, frames in groups.items():
        frames = sorted(frames, key=lambda f: f["timestamp"])
        occ_path = frames[0].get("occ_path", "")
        name = Path(occ_path.replace("\\", "/")).parent.name if occ_path else token
        scenes.append((name or token, token, frames))
    return scenes


def _boxes(frames: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Agent boxes of every frame: VAD's SECOND-format ``gt_boxes`` (x, y, z, w, l, h, -yaw - pi/2) ->
    (x, y, z, length, width, height, yaw), only the boxes with ``valid_flag`` (lidar or radar points)."""
    out = empty_boxes(len(frames))
    rows: dict[str, list[np.ndarray]] = defaultdict(list)
    counts = []
    for frame in frames:
        if "gt_boxes" not in frame:
            counts.append(0)
            continue
        keep = np.asarray(frame.get("valid_flag", np.ones(len(frame["gt_boxes"]), bool)), bool)
        b = np.asarray(frame["gt_boxes"], np.float64)[keep]
        n = len(b)
        counts.append(n)
        rows["boxes"].append(
            np.stack([b[:, 0], b[:, 1], b[:, 2], b[:, 4], b[:, 3], b[:, 5], -(b[:, 6] + np.pi / 2)], 1)
        )
        names = np.asarray(frame.get("gt_names", ["others"] * len(keep)))[keep]
        rows["box_classes"].append(np.array([DETECTION_TO_OCC3D.get(str(x), 0) for x in names], np.int64))
        fut = np.asarray(frame.get("gt_agent_fut_trajs", np.zeros((len(keep), 2 * FUTURE_STEPS))), np.float32)[keep]
        rows["box_fut_trajs"].append(fut.reshape(n, FUTURE_STEPS, 2))
        rows["box_fut_masks"].append(
            np.asarray(frame.get("gt_agent_fut_masks", np.zeros((len(keep), FUTURE_STEPS))), np.float32)[keep]
        )
        rows["box_fut_yaws"].append(
            np.asarray(frame.get("gt_agent_fut_yaw", np.zeros((len(keep), FUTURE_STEPS))), np.float32)[keep]
        )
    out["box_offsets"] = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    for key, parts in rows.items():
        out[key] = np.concatenate(parts).astype(out[key].dtype)
    return out


def index_from_infos(infos: Any, root: str | Path, *, occ_root: str = "gts", source: str = "") -> SceneIndex:
    """Build a :class:`SceneIndex` from loaded infos; frame paths are ``{occ_root}/{scene}/{token}/labels.npz``.

    ``rel_poses`` and commands are taken from the file (``gt_ego_fut_trajs[0]``; ``pose_mode`` or
    ``gt_ego_fut_cmd``) when present, else computed from the poses with VAD's rule.
    """
    scenes = []
    for name, token, frames in scenes_of(infos):
        ego2global = np.stack([pose_matrix(f["ego2global_translation"], f["ego2global_rotation"]) for f in frames])
        lidar2ego = np.stack([pose_matrix(f["lidar2ego_translation"], f["lidar2ego_rotation"]) for f in frames])
        rel_poses, commands = ego_motion(ego2global @ lidar2ego)
        if all("gt_ego_fut_trajs" in f for f in frames):
            rel_poses = np.stack([np.asarray(f["gt_ego_fut_trajs"], np.float32)[0] for f in frames])
        cmd_key = "pose_mode" if "pose_mode" in frames[0] else "gt_ego_fut_cmd"
        if all(cmd_key in f for f in frames):
            commands = np.stack([np.asarray(f[cmd_key], np.float32) for f in frames])
        records = [
            {
                "token": f["token"],
                "path": f"{occ_root}/{name}/{f['token']}/labels.npz",
                "timestamp": int(f["timestamp"]),
            }
            for f in frames
        ]
        arrays = {
            "rel_poses": rel_poses.astype(np.float32),
            "commands": commands.astype(np.float32),
            "ego2global": ego2global,
            "lidar2ego": lidar2ego,
            **_boxes(frames),
        }
        scenes.append(SceneRecord(name, records, arrays, token))
    return SceneIndex(root=Path(root), scenes=scenes, source=source, external_frames=escapes(occ_root))


def convert_infos(
    pkl: str | Path, out_dir: str | Path, *, occ_root: str = "gts", overwrite: bool = False
) -> SceneIndex:
    """Convert an info pickle to ``out_dir/index.{json,npz}``. `occ_root` is where the Occ3D ``gts``
    folder is, relative to `out_dir` or absolute; an index already in `out_dir` is replaced only with
    `overwrite`."""
    refuse_existing_index(out_dir, overwrite)
    index = index_from_infos(load_infos(pkl), out_dir, occ_root=occ_root, source=f"converted from {Path(pkl).name}")
    index.save()
    return index
