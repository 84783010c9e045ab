"""Building a scene index straight from a nuScenes dataroot (its JSON tables), no devkit and no pickle.

Reads ``<dataroot>/<version>/{scene,sample,sample_data,ego_pose,calibrated_sensor,sensor,
sample_annotation,instance,category}.json``. Per key frame: the ego pose and the LIDAR_TOP calibration,
``rel_poses`` and the driving command by VAD's rule (:func:`occworlds.data.geometry.ego_motion`), and
the annotated agents with at least one lidar or radar point (VAD's ``valid_flag``) as boxes in the
lidar frame with their next 6 per-step offsets and heading changes, following each instance's track.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from ..errors import InputError, MissingFileError
from .geometry import FUTURE_STEPS, ego_motion, invert, pose_matrix, quaternion_matrix, yaw_of
from .index import SceneIndex, SceneRecord, empty_boxes, escapes, refuse_existing_index

__all__ = ["NUSCENES_TO_OCC3D", "build_index", "occ3d_class"]

NUSCENES_TO_OCC3D = {  # category-name prefixes -> Occ3D ids; anything else is 'others' (0)
    "human.pedestrian": 7,
    "vehicle.bicycle": 2,
    "vehicle.bus": 3,
    "vehicle.car": 4,
    "vehicle.emergency": 4,
    "vehicle.construction": 5,
    "vehicle.motorcycle": 6,
    "vehicle.trailer": 9,
    "vehicle.truck": 10,
    "movable_object.barrier": 1,
    "movable_object.trafficcone": 8,
}
TABLES = (
    "scene",
    "sample",
    "sample_data",
    "ego_pose",
    "calibrated_sensor",
    "sensor",
    "sample_annotation",
    "instance",
    "category",
)


def occ3d_class(category: str) -> int:
    """Occ3D class id of a nuScenes category name."""
    for prefix, cls in NUSCENES_TO_OCC3D.items():
        if category.startswith(prefix):
            return cls
    return 0


def _load_tables(dataroot: Path, version: str) -> dict[str, list[dict[str, Any]]]:
    folder = dataroot / version
    if not folder.is_dir():
        raise MissingFileError(
            f"{folder} does not exist: pass the nuScenes dataroot and its version (e.g. v1.0-trainval)."
        )
    tables = {}
    for name in TABLES:
        path = folder / f"{name}.json"
        if not path.is_file():
            raise MissingFileError(f"{path} is missing from the nuScenes tables.")
        tables[name] = json.loads(path.read_text())
    return tables


def _agents(sample_token: str, lidar_from_global: np.ndarray, db: dict[str, Any]) -> dict[str, np.ndarray]:
    """Boxes of one key frame in its lidar frame, with their future per-step offsets and yaw changes."""
    rows = []
    for ann in db["annotations_of"][sample_token]:
        if ann.get("num_lidar_pts", 1) + ann.get("num_radar_pts", 0) <= 0:
            continue
        track = [ann]
        while len(track) <= FUTURE_STEPS and track[-1]["next"]:
            track.append(db["annotation"][track[-1]["next"]])
        centres = np.array([a["translation"] for a in track])  # global
        local = (lidar_from_global[:3, :3] @ centres.T).T + lidar_from_global[:3, 3]
        yaws = np.array([yaw_of(lidar_from_global[:3, :3] @ quaternion_matrix(a["rotation"])) for a in track])
        offsets, masks, dyaw = np.zeros((FUTURE_STEPS, 2)), np.zeros(FUTURE_STEPS), np.zeros(FUTURE_STEPS)
        steps = len(track) - 1
        offsets[:steps] = np.diff(local[:, :2], axis=0)
        masks[:steps] = 1
        dyaw[:steps] = np.angle(np.exp(1j * np.diff(yaws)))  # wrapped to (-pi, pi]
        width, length, height = ann["size"]  # nuScenes stores width, length, height
        category = db["category_of_instance"][ann["instance_token"]]
        box = np.array([*local[0], length, width, height, yaws[0]])
        rows.append((box, occ3d_class(category), offsets, masks, dyaw))
    out = empty_boxes(1)
    if rows:
        out["boxes"] = np.stack([r[0] for r in rows]).astype(np.float32)
        out["box_classes"] = np.array([r[1] for r in rows], np.int64)
        out["box_fut_trajs"] = np.stack([r[2] for r in rows]).astype(np.float32)
        out["box_fut_masks"] = np.stack([r[3] for r in rows]).astype(np.float32)
        out["box_fut_yaws"] = np.stack([r[4] for r in rows]).astype(np.float32)
    out["box_offsets"] = np.array([0, len(rows)], np.int64)
    return out


def build_index(
    dataroot: str | Path,
    out_dir: str | Path,
    *,
    version: str = "v1.0-trainval",
    occ_root: str = "gts",
    scenes: list[str] | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> SceneIndex:
    """Build and save the index of a nuScenes dataroot; frame paths are ``{occ_root}/{scene}/{token}/labels.npz``.
    An index already in `out_dir` is replaced only with `overwrite`."""
    refuse_existing_index(out_dir, overwrite)
    tables = _load_tables(Path(dataroot), version)
    by_token = {name: {row["token"]: row for row in tables[name]} for name in TABLES if name != "sensor"}
    channel_of = {row["token"]: row["channel"] for row in tables["sensor"]}
    lidar_of_sample = {}
    for sd in tables["sample_data"]:
        calib = by_token["calibrated_sensor"][sd["calibrated_sensor_token"]]
        if sd.get("is_key_frame", True) and channel_of[calib["sensor_token"]] == "LIDAR_TOP":
            lidar_of_sample[sd["sample_token"]] = sd
    annotations_of = defaultdict(list)
    for ann in tables["sample_annotation"]:
        annotations_of[ann["sample_token"]].append(ann)
    db = {
        "annotation": by_token["sample_annotation"],
        "annotations_of": annotations_of,
        "category_of_instance": {
            t: by_token["category"][i["category_token"]]["name"] for t, i in by_token["instance"].items()
        },
    }
    records = []
    chosen = [s for s in tables["scene"] if scenes is None or s["name"] in scenes]
    for scene in tqdm(chosen, desc="indexing scenes", unit="scene", disable=not progress):
        samples, token = [], scene["first_sample_token"]
        while token:
            samples.append(by_token["sample"][token])
            token = samples[-1]["next"]
        ego2global, lidar2ego, frames, boxes = [], [], [], []
        for sample in samples:
            sd = lidar_of_sample.get(sample["token"])
            if sd is None:
                raise InputError(f"sample {sample['token']} of {scene['name']} has no LIDAR_TOP key frame.")
            ego = by_token["ego_pose"][sd["ego_pose_token"]]
            calib = by_token["calibrated_sensor"][sd["calibrated_sensor_token"]]
            ego2global.append(pose_matrix(ego["translation"], ego["rotation"]))
            lidar2ego.append(pose_matrix(calib["translation"], calib["rotation"]))
            boxes.append(_agents(sample["token"], invert(ego2global[-1] @ lidar2ego[-1]), db))
            path = f"{occ_root}/{scene['name']}/{sample['token']}/labels.npz"
            # The lidar token names the frame in OpenOccupancy's files (data convert --poses-from).
            frames.append(
                {
                    "token": sample["token"],
                    "lidar_token": sd["token"],
                    "path": path,
                    "timestamp": int(sample["timestamp"]),
                }
            )
        ego2global, lidar2ego = np.stack(ego2global), np.stack(lidar2ego)
        rel_poses, commands = ego_motion(ego2global @ lidar2ego)
        arrays = {"rel_poses": rel_poses, "commands": commands, "ego2global": ego2global, "lidar2ego": lidar2ego}
        counts = [int(b["box_offsets"][1]) for b in boxes]
        arrays["box_offsets"] = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        for key in ("boxes", "box_classes", "box_fut_trajs", "box_fut_masks", "box_fut_yaws"):
            arrays[key] = np.concatenate([b[key] for b in boxes])
        records.append(SceneRecord(scene["name"], frames, arrays, scene["token"]))
    source = f"nuScenes {version} at {dataroot}"
    index = SceneIndex(root=Path(out_dir), scenes=records, source=source, external_frames=escapes(occ_root))
    index.save()
    return index
