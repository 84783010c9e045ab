"""The ego state a world model reads and plans, one step per frame.

OccWorld's step (``rel_poses``) is the next frame's origin in this frame's lidar axes, (x right,
y forward) metres. It carries no turn, so a rollout moving its frames by the plan cannot rotate them.
A forecaster with ``ego_yaw`` reads and plans a third column, the heading change that goes with the
step (radians, counter-clockwise about z; the window's ``rel_yaws``): an SE(2) step.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

__all__ = ["compose_steps", "ego_steps"]


def ego_steps(window: Mapping[str, torch.Tensor], pose_dims: int) -> torch.Tensor:
    """A window's ego steps ``(..., T, pose_dims)`` for a model with `pose_dims` columns: its
    ``rel_poses``, then its ``rel_yaws`` when the model plans turns."""
    if pose_dims == 2:
        return window["rel_poses"]
    if pose_dims == 3:
        return torch.cat([window["rel_poses"], window["rel_yaws"][..., None].to(window["rel_poses"].dtype)], -1)
    raise ValueError(f"pose_dims is 2 (x, y) or 3 (x, y, yaw), got {pose_dims}.")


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
