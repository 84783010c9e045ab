"""Poses, frames and the ego quantities the world models consume, computed as VAD / OccWorld do.

Frames: nuScenes' *global* frame; the *ego* frame (x forward, y left, z up; the frame of Occ3D's voxel
grid); the *lidar* frame of LIDAR_TOP (x right, y forward, z up; the frame of ``rel_poses``, commands
and agent boxes, as in VAD's info files). Poses are 4 x 4 homogeneous matrices ``target_from_source``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "FUTURE_STEPS",
    "NUSCENES_LIDAR_AXES",
    "TURN_THRESHOLD_M",
    "ego_motion",
    "future_positions",
    "invert",
    "pose_matrix",
    "quaternion_matrix",
    "step_yaws",
    "yaw_matrix",
    "yaw_of",
]

# LIDAR_TOP's axes in the ego frame (x right, y forward: a turn of -90 degrees about z), without its
# offset: the nominal mounting of nuScenes' lidar, and the lidar frame of sources that have none.
NUSCENES_LIDAR_AXES = np.array(
    [[0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
FUTURE_STEPS = 6  # 3 s at 2 Hz: the horizon of the driving command and of agents' future trajectories
TURN_THRESHOLD_M = 2.0  # VAD: lateral offset of the 3 s endpoint beyond +-2 m is a turn


def quaternion_matrix(wxyz: np.ndarray | list[float]) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> 3 x 3 rotation matrix."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_matrix(yaw: float) -> np.ndarray:
    """Rotation by `yaw` radians about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_matrix(translation: np.ndarray | list[float], rotation: np.ndarray) -> np.ndarray:
    """4 x 4 pose from a translation and a 3 x 3 rotation or a (w, x, y, z) quaternion."""
    rotation = np.asarray(rotation, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = quaternion_matrix(rotation) if rotation.shape == (4,) else rotation
    out[:3, 3] = translation
    return out


def invert(pose: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4 x 4 poses (..., 4, 4)."""
    out = np.zeros_like(pose)
    rot_t = np.swapaxes(pose[..., :3, :3], -1, -2)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -(rot_t @ pose[..., :3, 3:])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def yaw_of(rotation: np.ndarray) -> np.ndarray:
    """Heading about z of rotation matrices (..., 3, 3)."""
    return np.arctan2(rotation[..., 1, 0], rotation[..., 0, 0])


def future_positions(global_from_lidar: np.ndarray, steps: int = FUTURE_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's next `steps` lidar origins in its own lidar frame: ``(T, steps, 2)`` x, y metres and
    ``(T, steps)`` bool, False past the scene's end (where the last frame is repeated, so the ego seems
    to stop). The exact future path, composed through every rotation: VAD's ``gt_ego_fut_trajs`` summed."""
    T = len(global_from_lidar)
    later = np.arange(T)[:, None] + np.arange(1, steps + 1)  # (T, steps) frame indices
    origins = global_from_lidar[np.minimum(later, T - 1), :3, 3]  # (T, steps, 3) in global
    lidar_from_global = invert(global_from_lidar)
    local = np.einsum("tij,tsj->tsi", lidar_from_global[:, :3, :3], origins) + lidar_from_global[:, None, :3, 3]
    return local[..., :2], later < T


def step_yaws(global_from_lidar: np.ndarray) -> np.ndarray:
    """``(T,)`` float32 radians: the heading of frame t+1 in frame t's lidar axes (counter-clockwise
    about z), the turn that goes with ``rel_poses[t]``; zero for the scene's last frame, as its step is."""
    rotations = global_from_lidar[:, :3, :3]
    turns = np.zeros(len(rotations), np.float32)
    turns[:-1] = yaw_of(np.swapaxes(rotations[:-1], -1, -2) @ rotations[1:])
    return turns


def ego_motion(global_from_lidar: np.ndarray, steps: int = FUTURE_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """``rel_poses (T, 2)`` and one-hot ``commands (T, 3)`` of a scene's frames, by VAD's converter rule.

    ``rel_poses[t]`` is the first of frame t's :func:`future_positions` (OccWorld's
    ``gt_ego_fut_trajs[0]``; zero for the scene's last frame); the command is *turn right* ``[1, 0, 0]``
    if the endpoint's x >= 2 m (the last frame repeated past the scene's end), *turn left* ``[0, 1, 0]``
    if x <= -2 m, else *go straight* ``[0, 0, 1]``.
    """
    positions, _ = future_positions(global_from_lidar, steps)
    lateral = positions[:, -1, 0]
    mode = np.select([lateral >= TURN_THRESHOLD_M, lateral <= -TURN_THRESHOLD_M], [0, 1], default=2)
    return positions[:, 0].astype(np.float32), np.eye(3, dtype=np.float32)[mode]
