"""Writing synthetic scenes to disk in exactly the Occ3D layout, with a scene index.

Every scene is deterministic given (seed, scene number). The ego's first decision at an
intersection cycles through straight, left and right with the scene number, so that all three
commands occur in any few scenes.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..._io import atomic_folder, check_output
from ..._utils import check_allocation, positive_finite
from ...contract import FRAME_RATE_HZ, OCC3D_CLASS_NAMES
from ...errors import InputError
from ..geometry import FUTURE_STEPS, ego_motion, invert, pose_matrix, yaw_matrix, yaw_of
from ..index import SceneIndex, SceneRecord
from ..occ3d import write_frame
from .render import render_frame, visibility
from .traffic import AgentTrack, simulate
from .world import generate_world

__all__ = ["LIDAR2EGO", "SynthConfig", "synthesize"]

# LIDAR_TOP as mounted on the nuScenes car: 0.94 m ahead of the ego origin, 1.84 m up, x to the right.
LIDAR2EGO = pose_matrix([0.94, 0.0, 1.84], yaw_matrix(-np.pi / 2))
CAMERA_HEIGHT = 1.5
# The per-voxel fields every synthetic frame carries (render.py says how they are made).
SYNTHETIC_FIELDS = {
    "flow": {"unit": "m/s", "axes": "x forward, y left (each frame's ego axes)", "components": 2},
    "instance": {"meaning": "the agent's number in its scene, from 1; 0 for the static world", "components": 1},
}


@dataclass(frozen=True)
class SynthConfig:
    """Settings of a synthetic dataset: grid, voxels, scene count and length, traffic and the random seed."""

    grid_size: tuple[int, int, int] = (200, 200, 16)  # Occ3D-nuScenes; e.g. (100, 100, 8) for CPU work
    voxel_size: float = 0.4
    frames: int = 40  # per scene: 20 s at 2 Hz, as a nuScenes scene
    world_size: float = 420.0  # metres, the side of the square city

    def __post_init__(self) -> None:
        if len(self.grid_size) != 3 or min(self.grid_size) < 1 or self.frames < 1:
            raise InputError(
                f"grid_size is (X, Y, Z) voxels, each >= 1, and frames >= 1; got {self.grid_size}, {self.frames}."
            )
        positive_finite(self.voxel_size, "voxel_size")
        positive_finite(self.world_size, "world_size")
        X, Y, Z = self.grid_size  # the renderer's and the visibility sweeps' arrays, about 24 bytes a voxel
        check_allocation(X * Y * Z, 24, f"A synthetic grid of {X} x {Y} x {Z} voxels")


def _token(seed: int, scene: int, frame: int) -> str:
    return hashlib.sha1(f"occworlds-synth/{seed}/{scene}/{frame}".encode()).hexdigest()[:32]


def _agent_boxes(
    agents: list[AgentTrack], t: int, frames: int, global_from_lidar: np.ndarray, reach: float
) -> dict[str, np.ndarray]:
    """Boxes of frame t within `reach` of the lidar, in its frame, with the next 6 per-step offsets and
    heading changes (masked past the scene's end)."""
    lidar_from_global = invert(global_from_lidar)
    rows = []
    for a in agents:
        if np.hypot(*(a.xy[t] - global_from_lidar[:2, 3])) > reach:
            continue
        steps = min(FUTURE_STEPS, frames - 1 - t)
        track = np.concatenate([a.xy[t : t + steps + 1], np.zeros((steps + 1, 1))], 1)  # (steps + 1, 3) on the ground
        local = (lidar_from_global[:3, :3] @ track.T).T + lidar_from_global[:3, 3]
        yaws = yaw_of(lidar_from_global[:3, :3] @ np.stack([yaw_matrix(y) for y in a.yaw[t : t + steps + 1]]))
        offsets, masks, dyaw = np.zeros((FUTURE_STEPS, 2)), np.zeros(FUTURE_STEPS), np.zeros(FUTURE_STEPS)
        offsets[:steps] = np.diff(local[:, :2], axis=0)
        masks[:steps] = 1
        dyaw[:steps] = np.angle(np.exp(1j * np.diff(yaws)))
        length, width, height = a.size
        box = [local[0, 0], local[0, 1], local[0, 2] + height / 2, length, width, height, yaws[0]]
        rows.append((box, a.cls, offsets, masks, dyaw))
    return {
        "boxes": np.array([r[0] for r in rows], np.float32).reshape(-1, 7),
        "box_classes": np.array([r[1] for r in rows], np.int64),
        "box_fut_trajs": np.array([r[2] for r in rows], np.float32).reshape(-1, FUTURE_STEPS, 2),
        "box_fut_masks": np.array([r[3] for r in rows], np.float32).reshape(-1, FUTURE_STEPS),
        "box_fut_yaws": np.array([r[4] for r in rows], np.float32).reshape(-1, FUTURE_STEPS),
    }


def synthesize(
    out_dir: str | Path,
    scenes: int = 10,
    *,
    seed: int = 0,
    config: SynthConfig = SynthConfig(),
    first_scene: int = 0,
    overwrite: bool = False,
    progress: bool = True,
) -> SceneIndex:
    """Generate `scenes` scenes into ``out_dir/gts/<scene>/<token>/labels.npz`` and ``out_dir/index.*``.

    The dataset is written beside `out_dir` and renamed into place: an interrupted run leaves the old
    one or none. A folder that is not empty is replaced only with `overwrite`.
    Returns the index; ``index.source`` records the seed, the config and the frames per second.
    """
    out_dir = check_output(Path(out_dir), overwrite=overwrite)
    X, Y, Z = config.grid_size
    v = config.voxel_size
    started = time.perf_counter()
    with atomic_folder(out_dir) as tmp:  # killed half-way: the old dataset (or none), never a mix
        with tqdm(total=scenes * config.frames, desc="synthesizing", unit="frame", disable=not progress) as bar:
            records = [_scene(number, seed, config, tmp, bar) for number in range(first_scene, first_scene + scenes)]
        fps = scenes * config.frames / max(time.perf_counter() - started, 1e-9)
        index = SceneIndex(
            root=out_dir,
            scenes=records,
            dataset="occworlds-synthetic",
            grid={
                "size": [X, Y, Z],
                "voxel_size": v,
                "range": [-X * v / 2, -Y * v / 2, -1.0, X * v / 2, Y * v / 2, -1.0 + Z * v],
                "num_classes": 18,
                "free_class": 17,
                "class_names": list(OCC3D_CLASS_NAMES),
                "fields": SYNTHETIC_FIELDS,
            },
            source=f"occworlds synthetic world, seed {seed}, scenes {first_scene}..{first_scene + scenes - 1}, "
            f"{config}, {fps:.1f} frames/s",
        )
        index.save(tmp)
    return index


def _scene(number: int, seed: int, config: SynthConfig, folder: Path, bar: tqdm) -> SceneRecord:
    """Scene `number` of the world of `seed`: its frames written into `folder`, its record returned."""
    X, Y, _ = config.grid_size
    v = config.voxel_size
    rng = np.random.default_rng([seed, number])
    world = generate_world(rng, size=config.world_size)
    ego, agents = simulate(world, rng, config.frames, ("straight", "left", "right")[number % 3])
    name = f"synth-{number:04d}"
    ego2global = np.stack([pose_matrix([*ego.xy[t], 0.0], yaw_matrix(ego.yaw[t])) for t in range(config.frames)])
    global_from_lidar = ego2global @ LIDAR2EGO
    frames, boxes = [], []
    lidar_xy = (LIDAR2EGO[0, 3], LIDAR2EGO[1, 3])
    for t in range(config.frames):
        sem, flow, instance = render_frame(
            world, ego.xy[t], float(ego.yaw[t]), [(a, t) for a in agents], config.grid_size, v, 1 / FRAME_RATE_HZ
        )
        occupied = sem != 17
        mask_lidar = visibility(occupied, v, (*lidar_xy, LIDAR2EGO[2, 3]))
        mask_camera = visibility(occupied, v, (*lidar_xy, CAMERA_HEIGHT))
        token = _token(seed, number, t)
        path = f"gts/{name}/{token}/labels.npz"
        digest = write_frame(folder / path, sem, mask_lidar, mask_camera, flow=flow, instance=instance)
        frames.append({"token": token, "path": path, "timestamp": int(t * 500_000), "sha256": digest})
        boxes.append(_agent_boxes(agents, t, config.frames, global_from_lidar[t], reach=np.hypot(X, Y) * v / 2 + 20))
        bar.update()
    rel_poses, commands = ego_motion(global_from_lidar)
    arrays = {
        "rel_poses": rel_poses,
        "commands": commands,
        "ego2global": ego2global,
        "lidar2ego": np.repeat(LIDAR2EGO[None], config.frames, 0),
        "box_offsets": np.concatenate([[0], np.cumsum([len(b["boxes"]) for b in boxes])]).astype(np.int64),
    }
    for key in ("boxes", "box_classes", "box_fut_trajs", "box_fut_masks", "box_fut_yaws"):
        arrays[key] = np.concatenate([b[key] for b in boxes])
    return SceneRecord(name, frames, arrays, hashlib.sha1(name.encode()).hexdigest()[:32])
