"""The ego state a world model reads and plans, one step per frame.

OccWorld's step (``rel_poses``) is the next frame's origin in this frame's lidar axes, (x right,
y forward) metres. It carries no turn, so a rollout moving its frames by the plan cannot rotate them.
A forecaster with ``ego_yaw`` reads and plans a third column, the heading change that goes with the
step (radians, counter-clockwise about z; the window's ``rel_yaws``): an SE(2) step.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F

from .errors import InputError

__all__ = ["compose_steps", "ego_steps", "lidar_offset", "move_ids", "to_ego_origin", "to_next_frame"]


def ego_steps(window: Mapping[str, torch.Tensor], pose_dims: int) -> torch.Tensor:
    """A window's ego steps ``(..., T, pose_dims)`` for a model with `pose_dims` columns: its
    ``rel_poses``, then its ``rel_yaws`` when the model plans turns."""
    if pose_dims == 2:
        return window["rel_poses"]
    if pose_dims == 3:
        return torch.cat([window["rel_poses"], window["rel_yaws"][..., None].to(window["rel_poses"].dtype)], -1)
    raise InputError(f"pose_dims is 2 (x, y) or 3 (x, y, yaw), got {pose_dims}.")


def compose_steps(steps: torch.Tensor) -> torch.Tensor:
    """Steps ``(..., S, P)`` -> the poses they reach ``(..., S, P)`` in the first step's frame: the
    positions, then (P = 3) the headings.

    (x, y) steps are summed, as OccWorld does (each step is in its own frame's axes, so on a turn the
    sum drifts: docs/evaluation.md). (x, y, yaw) steps are composed: each is rotated by the turns before it.
    """
    if steps.shape[-1] == 2:
        return steps.cumsum(-2)
    heading = steps[..., 2:].cumsum(-2)  # (..., S, 1)
    before = heading - steps[..., 2:]  # the turns before each step
    cos, sin = before.cos(), before.sin()
    x, y = steps[..., :1], steps[..., 1:2]
    return torch.cat([(cos * x - sin * y).cumsum(-2), (sin * x + cos * y).cumsum(-2), heading], -1)


def lidar_offset(lidar2ego: torch.Tensor) -> torch.Tensor:
    """Where the lidar sits from the ego origin, in its own (x right, y forward) axes: ``(..., 4, 4)``
    mountings -> ``(..., 2)`` metres (nuScenes' LIDAR_TOP: about 0.94 m ahead, ``(0, 0.94)``)."""
    rotation, origin = lidar2ego[..., :2, :2], lidar2ego[..., :2, 3]
    return (rotation.transpose(-1, -2) @ origin[..., None])[..., 0]


def to_ego_origin(poses: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """Poses of the lidar ``(..., P)`` (x, y and, P = 3, the heading, in lidar axes: what
    :func:`compose_steps` gives) -> the same poses of the ego origin, the lidar being `offset` ``(..., 2)``
    from it (:func:`lidar_offset`, broadcast over the poses). The grids are centred on the ego origin:
    moved by the lidar's step on a turn, a grid lands (R - I) offset off, 0.19 m at 0.2 rad with
    nuScenes' mounting. Without a heading the two are the same."""
    if poses.shape[-1] == 2:
        return poses
    cos, sin = poses[..., 2].cos(), poses[..., 2].sin()
    x, y = offset[..., 0].to(poses.dtype), offset[..., 1].to(poses.dtype)
    turned = torch.stack([(cos - 1) * x - sin * y, sin * x + (cos - 1) * y], -1)  # (R - I) offset
    return torch.cat([poses[..., :2] - turned, poses[..., 2:]], -1)


def to_next_frame(
    x: torch.Tensor, rel_poses: torch.Tensor, extent: tuple[float, float], mode: str = "bilinear"
) -> torch.Tensor:
    """Move every frame's features into the next frame's grid by its ego step.

    x ``(B, T, C, h, w)`` on a grid of `extent` metres along (X forward, Y left) with the ego at its
    centre; rel_poses ``(B, T, 2)`` the next frame's origin in this frame's lidar axes (x right,
    y forward; :mod:`occworlds.data.geometry`), or ``(B, T, 3)`` with the next frame's heading too
    (radians, counter-clockwise; :mod:`occworlds.ego`), which turns the grid as well. Interpolated by
    `mode` (``grid_sample``'s); cells that come into view repeat the grid's edge (the road goes on), a
    better first guess than nothing.
    """
    B, T, C, h, w = x.shape
    forward, left = rel_poses[..., 1].reshape(-1), -rel_poses[..., 0].reshape(-1)  # (B T,) metres, ego axes
    yaw = rel_poses[..., 2].reshape(-1) if rel_poses.shape[-1] == 3 else torch.zeros_like(forward)
    cos, sin = yaw.cos(), yaw.sin()
    # A cell of frame t+1 at p (X forward, Y left) lies at R(yaw) p + step in frame t. grid_sample's
    # coordinates are (Y, X) scaled to [-1, 1] by the half extents, hence the ratios off the diagonal.
    ratio = extent[0] / extent[1]
    theta = torch.stack(
        [
            torch.stack([cos, sin * ratio, 2 * left / extent[1]], -1),
            torch.stack([-sin / ratio, cos, 2 * forward / extent[0]], -1),
        ],
        1,
    ).to(x.dtype)  # (B T, 2, 3)
    grid = F.affine_grid(theta, [B * T, C, h, w], align_corners=False)
    moved = F.grid_sample(x.reshape(B * T, C, h, w), grid, mode=mode, padding_mode="border", align_corners=False)
    return moved.view(B, T, C, h, w)


def move_ids(ids: torch.Tensor, rel_poses: torch.Tensor, extent: tuple[float, float]) -> torch.Tensor:
    """Integer maps ``(B, T, C, h, w)`` (token or class ids) moved by :func:`to_next_frame` to the
    nearest cell: still ids, exact in float32 below 2 ** 24."""
    return to_next_frame(ids.float(), rel_poses, extent, mode="nearest").round().long()
