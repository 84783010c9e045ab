"""The other agents forecast from their boxes (ours, off in OccWorld and CascadeOcc; ``agent_forecaster``).

Copying the last frame with each agent repeating its last observed step (``copy_agents="last_step"``,
the agents of the ``past-motion`` and ``warp+agents-cv`` references) misses what an agent does next:
it brakes for a stop, pulls away, follows the arc of a turn. :class:`AgentForecaster` learns that from
the boxes of the observed frames: each agent's last few steps (matched from frame to frame through the
boxes, :func:`~occworlds.models.agent_motion.observed_tracks`), its class and its size give its next
steps, as a correction of the last step repeated, so that an untrained forecaster is that reference
exactly. The voxel copy then moves each agent's voxels along the forecast (``copy_agents="forecast"``,
:func:`~occworlds.models.agent_motion.move_agents`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .agent_motion import AgentTracks, with_futures

__all__ = ["AgentForecaster", "agent_loss"]

STEP_SCALE = 5.0  # metres: the features' unit, about a car's step at 10 m/s in 0.5 s


def _rotate(xy: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Vectors (..., 2) turned by `angle` (...) radians, anticlockwise."""
    cos, sin = angle.cos(), angle.sin()
    return torch.stack([xy[..., 0] * cos - xy[..., 1] * sin, xy[..., 0] * sin + xy[..., 1] * cos], -1)


class AgentForecaster(nn.Module):
    """Each agent's next `steps` steps from its last `history` observed steps, its class and its size.

    The steps are read in the agent's own axes (along and across its box's heading), so that a manoeuvre
    reads the same wherever it happens; the output is a correction added to the last observed step
    repeated, and its layer starts at zero: untrained, the forecast is ``copy_agents="last_step"``'s."""

    def __init__(self, history: int, num_classes: int, steps: int = 6, width: int = 128) -> None:
        super().__init__()
        self.history, self.num_classes, self.steps = history, num_classes, steps
        features = history * 4 + num_classes + 3  # per step: along, across, turn, seen; the class; the size
        self.net = nn.Sequential(nn.Linear(features, width), nn.GELU(), nn.Linear(width, width), nn.GELU())
        self.out = nn.Linear(width, steps * 3)  # per future step: along, across, turn
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, tracks: AgentTracks) -> dict[str, torch.Tensor]:
        """-> the agents of `tracks` with their forecast futures (on this module's device): ``box_fut_trajs``
        (B, N, S, 2) per-step offsets in their frame's lidar axes, ``box_fut_yaws`` (B, N, S), every step valid."""
        device = self.out.weight.device
        agents = {k: v.to(device) for k, v in tracks.agents.items()}
        heading = agents["boxes"][..., 6, None]  # (B, N, 1)
        steps = _rotate(tracks.steps.to(device), -heading)  # (B, N, K, 2): along, across the agent
        spins = tracks.spins.to(device)
        classes = F.one_hot(agents["box_classes"].long().clamp(0, self.num_classes - 1), self.num_classes)
        features = torch.cat(
            [
                (steps / STEP_SCALE).flatten(2),
                spins,
                tracks.seen.to(device).float(),
                classes.float(),
                agents["boxes"][..., 3:6] / STEP_SCALE,
            ],
            -1,
        )  # (B, N, F)
        correction = self.out(self.net(features)).unflatten(-1, (self.steps, 3))  # (B, N, S, 3)
        along = steps[:, :, :1] + STEP_SCALE * correction[..., :2]  # (B, N, S, 2): the last step, corrected
        return with_futures(agents, _rotate(along, heading), spins[..., :1] + correction[..., 2])


def agent_loss(
    forecast: dict[str, torch.Tensor], truth: dict[str, torch.Tensor], yaw_metres: float = 1.0
) -> torch.Tensor:
    """The mean distance (m) between the forecast and the true positions of every valid agent at every
    step it is still in the data (of the summed offsets: motion forecasting's average displacement
    error), plus `yaw_metres` x the error of its summed heading change (rad). Fields (B, N, S, ...)."""
    alive = truth["valid"][..., None] & (truth["box_fut_masks"].cumprod(-1) > 0)  # (B, N, S)
    position = (forecast["box_fut_trajs"].cumsum(2) - truth["box_fut_trajs"].cumsum(2)).norm(dim=-1)
    heading = (forecast["box_fut_yaws"].cumsum(2) - truth["box_fut_yaws"].cumsum(2)).abs()
    error = position + yaw_metres * heading  # (B, N, S)
    return (error * alive).sum() / alive.sum().clamp(min=1)  # 0, with a graph, where no agent has a future
