"""Ours, off in OccWorld and CascadeOcc: a planner term read from the ego's own recent steps.

OccWorld plans each next step from its pose branch, whose pose tokens pass through attention,
layer norms and the scene before the pose decoder. On `synthetic-v1` that planner ends further from
the truth than repeating the last step (docs/results.md), although how the ego has been speeding up,
braking and turning over its last few steps says much of what it does next. This term reads those
steps directly: a small MLP over the last ``steps`` ego steps and the current command, adding a
correction to every mode's planned step. Its output layer starts at zero, so an untrained term
changes nothing.
"""

from __future__ import annotations

import torch
from einops import rearrange
from torch import nn

from ..errors import InputError

__all__ = ["EgoHistoryPlanner"]


class EgoHistoryPlanner(nn.Module):
    """Per position t: [ego steps t-K+1 .. t, command t] -> a correction of every mode's step t+1.

    Causal by construction: position t reads frames <= t only. Before a sequence's first frame the
    first step is repeated (the ego drove on as it does then, rather than stood still). With a rollout
    cache it keeps the last K-1 steps, so a pass over new frames equals a pass over all of them.
    """

    def __init__(self, steps: int, pose_dims: int, num_modes: int, num_commands: int = 3, hidden: int = 128) -> None:
        super().__init__()
        if steps < 1:
            raise InputError(f"The ego-history planner reads the last steps >= 1 ego steps, got {steps}.")
        self.steps, self.pose_dims = steps, pose_dims
        self.net = nn.Sequential(
            nn.Linear(steps * pose_dims + num_commands, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, num_modes * pose_dims),
        )
        nn.init.zeros_(self.net[-1].weight)  # no correction before training
        nn.init.zeros_(self.net[-1].bias)

    def forward(
        self, rel_poses: torch.Tensor, commands: torch.Tensor, cache: dict[str, torch.Tensor] | None = None
    ) -> torch.Tensor:
        """rel_poses ``(B, T, P)``, commands ``(B, T, 3)`` of the frames given (those after the cached
        ones, when `cache` is a rollout cache slot) -> corrections ``(B, T, M, P)``."""
        K = self.steps
        earlier = None if cache is None else cache.get("steps")
        if earlier is None:
            earlier = rel_poses[:, :1].expand(-1, K - 1, -1)  # (B, K-1, P): the first step repeated
        sequence = torch.cat([earlier, rel_poses], 1)  # (B, K-1+T, P)
        if cache is not None:
            cache["steps"] = sequence[:, sequence.shape[1] - (K - 1) :]
        recent = rearrange(sequence.unfold(1, K, 1), "b t p k -> b t (k p)")  # (B, T, K P), oldest first
        x = torch.cat([recent, commands.to(recent.dtype)], -1).to(self.net[0].weight.dtype)
        return rearrange(self.net(x), "b t (m p) -> b t m p", p=self.pose_dims)
