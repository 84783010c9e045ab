"""Reference points that learn nothing, to read a world model's numbers against."""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from ..contract import check_ego, check_occupancy
from .world_model import Forecast

__all__ = ["CopyLast"]


class CopyLast(nn.Module):
    """OccWorld's "Copy&Paste" row (its Table 1): every future frame is the last observed one; the
    trajectory keeps the last observed motion (constant velocity). Same ``forecast`` interface as
    :class:`~occworlds.models.WorldModel`, so :func:`~occworlds.evaluation.evaluate_forecasting` takes it."""

    name = "copy-last"

    def __init__(self, num_classes: int = 18) -> None:
        super().__init__()
        self.num_classes = num_classes

    def forecast(
        self,
        occ: torch.Tensor,
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        steps: int,
        *,
        future_commands: Literal["ground_truth", "hold"] = "ground_truth",
    ) -> Forecast:
        check_occupancy(occ, num_classes=self.num_classes)
        check_ego(rel_poses, commands[:, : rel_poses.shape[1]])
        H = occ.shape[1]
        occupancy = occ[:, -1:].expand(-1, steps, *occ.shape[2:])  # (B, S, X, Y, Z)
        motion = rel_poses[:, -1:].expand(-1, steps, -1)  # (B, S, 2)
        future = (
            commands[:, H : H + steps]
            if future_commands == "ground_truth"
            else commands[:, H - 1 : H].expand(-1, steps, -1)
        )
        poses = motion[:, :, None].expand(-1, -1, 3, -1)  # every mode the same
        return Forecast(occupancy, motion.cumsum(1), poses, future, [])
