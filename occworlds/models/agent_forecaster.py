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

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from .agent_motion import AgentTracks, observed_tracks, with_futures

__all__ = ["AgentForecaster", "AgentModes", "agent_loss"]

STEP_SCALE = 5.0  # metres: the features' unit, about a car's step at 10 m/s in 0.5 s


def _rotate(xy: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Vectors (..., 2) turned by `angle` (...) radians, anticlockwise."""
    cos, sin = angle.cos(), angle.sin()
    return torch.stack([xy[..., 0] * cos - xy[..., 1] * sin, xy[..., 0] * sin + xy[..., 1] * cos], -1)


class AgentModes(NamedTuple):
    """An agent forecaster's futures of each agent, one per mode, and how likely it finds each."""

    offsets: torch.Tensor  # (B, N, K, S, 2) per-step offsets in the frame's lidar axes
    spins: torch.Tensor  # (B, N, K, S) per-step heading changes
    logits: torch.Tensor  # (B, N, K) the modes' scores


class AgentForecaster(nn.Module):
    """Each agent's next `steps` steps, `modes` ways, from its last `history` observed steps, its class and
    its size.

    The steps are read in the agent's own axes (along and across its box's heading), so that a manoeuvre
    reads the same wherever it happens. Each mode is a correction added to the last observed step
    repeated; the first mode's layer and the scores' start at zero, so that untrained the likeliest
    forecast is ``copy_agents="last_step"``'s, and the other modes start apart, each to take a manoeuvre
    of its own (:func:`agent_loss` trains only the best)."""

    def __init__(self, history: int, num_classes: int, steps: int = 6, modes: int = 3, width: int = 128) -> None:
        super().__init__()
        self.history, self.num_classes, self.steps, self.num_modes = history, num_classes, steps, modes
        features = history * 4 + num_classes + 3  # per step: along, across, turn, seen; the class; the size
        self.net = nn.Sequential(nn.Linear(features, width), nn.GELU(), nn.Linear(width, width), nn.GELU())
        self.out = nn.Linear(width, modes * steps * 3 + modes)  # per mode and step: along, across, turn; scores
        with torch.no_grad():
            for rows in (slice(0, steps * 3), slice(modes * steps * 3, None)):  # the first mode, the scores
                self.out.weight[rows] = 0.0
                self.out.bias[rows] = 0.0

    def modes(self, tracks: AgentTracks) -> AgentModes:
        """Every mode's future of every agent of `tracks`, on this module's device."""
        device = self.out.weight.device
        boxes = tracks.agents["boxes"].to(device)
        heading = boxes[..., 6, None]  # (B, N, 1)
        steps = _rotate(tracks.steps.to(device), -heading)  # (B, N, K_past, 2): along, across the agent
        spins = tracks.spins.to(device)
        classes = F.one_hot(
            tracks.agents["box_classes"].to(device).long().clamp(0, self.num_classes - 1), self.num_classes
        )
        features = torch.cat(
            [
                (steps / STEP_SCALE).flatten(2),
                spins,
                tracks.seen.to(device).float(),
                classes.float(),
                boxes[..., 3:6] / STEP_SCALE,
            ],
            -1,
        )  # (B, N, F)
        out = self.out(self.net(features))
        correction = out[..., : -self.num_modes].unflatten(-1, (self.num_modes, self.steps, 3))  # (B, N, K, S, 3)
        along = steps[:, :, None, :1] + STEP_SCALE * correction[..., :2]  # the last step, corrected
        offsets = _rotate(along, heading[..., None])
        return AgentModes(offsets, spins[:, :, None, :1] + correction[..., 2], out[..., -self.num_modes :])

    def forward(self, tracks: AgentTracks) -> dict[str, torch.Tensor]:
        """-> the agents of `tracks` (on this module's device) with their likeliest forecast futures:
        ``box_fut_trajs`` (B, N, S, 2) per-step offsets in their frame's lidar axes, ``box_fut_yaws``
        (B, N, S), every step valid."""
        modes = self.modes(tracks)
        best = modes.logits.argmax(-1)[..., None, None]  # (B, N, 1, 1)
        offsets = modes.offsets.gather(2, best[..., None].expand(-1, -1, 1, self.steps, 2))[:, :, 0]
        spins = modes.spins.gather(2, best.expand(-1, -1, 1, self.steps))[:, :, 0]
        agents = {k: v.to(offsets.device) for k, v in tracks.agents.items()}
        return with_futures(agents, offsets, spins)

    def forecast(
        self, agents: dict[str, torch.Tensor], H: int, ego2global: torch.Tensor, lidar2ego: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """The agents of the last observed frame H - 1 of a window with their forecast futures, on the
        boxes' device: what :func:`~occworlds.models.agent_motion.observed_steps` gives with their last
        step repeated. `agents`: the window's box fields (B, T, N, ...); the poses (B, T, 4, 4)."""
        tracks = observed_tracks(agents, H - 1, ego2global, lidar2ego, self.history)
        return {k: v.to(agents["boxes"].device) for k, v in self(tracks).items()}


def agent_loss(
    modes: AgentModes, truth: dict[str, torch.Tensor], yaw_metres: float = 1.0, score_weight: float = 0.1
) -> torch.Tensor:
    """Winner takes all (as multimodal motion forecasters train, e.g. MultiPath): each agent's error is its
    best mode's average displacement error over the steps it is still in the data (of the summed offsets,
    m) plus `yaw_metres` x the error of its summed heading change (rad); the mean over the agents with a
    future, plus `score_weight` x the cross-entropy of the scores against the best mode. `truth`: the
    frame's box fields (B, N, S, ...) and ``valid``."""
    alive = (truth["valid"][..., None] & (truth["box_fut_masks"].cumprod(-1) > 0)).float()  # (B, N, S)
    position = (modes.offsets.cumsum(3) - truth["box_fut_trajs"][:, :, None].cumsum(3)).norm(dim=-1)
    heading = (modes.spins.cumsum(3) - truth["box_fut_yaws"][:, :, None].cumsum(3)).abs()
    steps = alive.sum(-1)  # (B, N)
    error = ((position + yaw_metres * heading) * alive[:, :, None]).sum(-1) / steps[..., None].clamp(min=1)  # (B, N, K)
    best = error.argmin(-1)  # (B, N)
    has = steps > 0
    if not has.any():
        return modes.offsets.sum() * 0.0  # nothing to learn in this batch: zero, with a graph all the same
    closest = error.gather(-1, best[..., None])[..., 0]
    return closest[has].mean() + score_weight * F.cross_entropy(modes.logits[has], best[has])
