"""Fitting a world model's agent forecaster on the training split's boxes, before stage 2 trains the rest.

The forecaster (``models.agent_forecaster``) reads only boxes and poses, so it needs no occupancy and
no tokens: its own few thousand steps over every scene's windows take seconds, where a stage-2 step
shows it one window (trained inside stage 2 on the synthetic-v1 recipe's 720 windows, it moved the
agents of the true-pose warp 0.1 mIoU at 1 s; fitted here, 1.8-2.0 in the three seeds' runs;
docs/history.md). Fitted once, it is frozen, and the world model trains as without it; a resumed run
has it in its checkpoint.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..data.dataset import frames_agents, stack_agents
from ..data.index import SceneIndex
from ..models.agent_forecaster import AgentForecaster, agent_loss
from ..models.agent_motion import observed_tracks
from .errors import TrainingError

__all__ = ["fit_agent_forecaster"]


def _batch(
    index: SceneIndex, windows: list[tuple[int, int]], frames: int
) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    """The box fields (B, T, N, ...) of the `windows` (scene, first frame) of `frames` frames, agents
    padded to the most of any, with their ``ego2global`` and ``lidar2ego`` (B, T, 4, 4)."""
    agents = stack_agents([frames_agents(index.scenes[s], t, t + frames) for s, t in windows])
    poses = [
        torch.from_numpy(np.stack([index.scenes[s].arrays[k][t : t + frames] for s, t in windows]))
        for k in ("ego2global", "lidar2ego")
    ]
    return agents, poses[0], poses[1]


def fit_agent_forecaster(
    forecaster: AgentForecaster,
    index: SceneIndex,
    *,
    steps: int,
    frames: int,
    batch_size: int = 8,
    lr: float = 2e-3,
    seed: int = 0,
) -> tuple[float, float]:
    """Train `forecaster` for `steps` steps on the boxes of `index`'s windows of `frames` frames: each
    step, `batch_size` windows at random and one frame of each, its agents forecast from what the
    window's earlier frames saw (:func:`~occworlds.models.agent_motion.observed_tracks`) and scored
    against the data's box futures (:func:`~occworlds.models.agent_forecaster.agent_loss`); AdamW,
    `lr` after 50 warm-up steps, cosine to zero. Deterministic for a `seed`. Leaves it frozen, in
    eval mode; -> the mean loss of the first and of the last tenth of the steps."""
    windows = [(s, t) for s, scene in enumerate(index.scenes) for t in range(len(scene) - frames + 1)]
    if not windows:
        raise TrainingError(
            f"no scene of {index.root} has {frames} frames, the windows the agent forecaster is fitted on: "
            "give data with longer scenes, or a shorter data.window."
        )
    rng = np.random.default_rng(seed)
    forecaster.requires_grad_(True).train()
    optimizer = torch.optim.AdamW(forecaster.parameters(), lr=lr, weight_decay=0.01)
    losses = []
    for step in range(steps):
        for group in optimizer.param_groups:
            group["lr"] = lr * min(1.0, (step + 1) / 50) * 0.5 * (1 + math.cos(math.pi * step / steps))
        chosen = [windows[i] for i in rng.integers(len(windows), size=batch_size)]
        agents, ego2global, lidar2ego = _batch(index, chosen, frames)
        frame = int(rng.integers(frames))
        tracks = observed_tracks(agents, frame, ego2global, lidar2ego, forecaster.history)
        truth = {k: v[:, frame].to(forecaster.out.weight.device) for k, v in agents.items()}
        loss = agent_loss(forecaster.modes(tracks), truth)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    forecaster.requires_grad_(False).eval()
    if not losses:  # steps=0: the forecaster stays at its start
        return float("nan"), float("nan")
    tenth = max(1, steps // 10)
    return float(np.mean(losses[:tenth])), float(np.mean(losses[-tenth:]))
