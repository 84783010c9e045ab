"""Reference points that learn nothing, to read a world model's numbers against.

- :class:`CopyLast`, OccWorld's "Copy&Paste": every future frame is the last observed one.
- :class:`CopyWarped`: the last observed frame moved into each future frame's ego grid with the true
  future ego poses, so the static world stays where it is while the ego drives through it. Cells that
  come into view (outside the last frame's grid) are free; a world model can beat the warp there.

Both plan at constant velocity (the last observed motion): the warp knows the true future ego motion,
and a trajectory taken from it would be the ground truth, not a reference.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import torch
from torch import nn

from ..contract import OCC3D_NUSCENES, OccupancySpec, check_ego, check_occupancy
from ..errors import InputError
from .world_model import Forecast

__all__ = ["BASELINES", "CopyLast", "CopyWarped", "warp_occupancy"]


def warp_occupancy(
    occ: torch.Tensor,
    source_from_target: torch.Tensor,
    spec: OccupancySpec = OCC3D_NUSCENES,
    outside: Literal["free", "edge"] = "free",
) -> torch.Tensor:
    """Resample frames into other ego frames by nearest voxel: occ ``(B, X, Y, Z)`` ids in the source
    frame, rigid poses ``(B, S, 4, 4)`` taking target-frame points to the source frame -> ``(B, S, X, Y, Z)``.

    Each target voxel takes the class of the source voxel its centre falls in; centres outside the
    source grid are free, or with ``outside="edge"`` take the nearest voxel of the grid (its edge
    repeated, as the world models' motion compensation does).
    """
    if outside not in ("free", "edge"):
        raise InputError(f"outside says what fills the cells coming into view: 'free' or 'edge', got {outside!r}.")
    B, X, Y, Z = occ.shape
    lo = torch.tensor(spec.point_cloud_range[:3], dtype=torch.float64, device=occ.device)
    v = spec.voxel_size
    axes = [
        lo[d] + (torch.arange(n, dtype=torch.float64, device=occ.device) + 0.5) * v for d, n in enumerate((X, Y, Z))
    ]
    centres = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)  # (N, 3) target-frame points
    pose = source_from_target.to(torch.float64)
    points = torch.einsum("bsij,nj->bsni", pose[..., :3, :3], centres) + pose[..., None, :3, 3]  # (B, S, N, 3)
    idx = torch.floor((points - lo) / v).long()
    size = torch.tensor([X, Y, Z], device=occ.device)
    inside = ((idx >= 0) & (idx < size)).all(-1)  # (B, S, N)
    if outside == "edge":
        idx, inside = torch.minimum(idx.clamp_min(0), size - 1), torch.ones_like(inside)
    idx = torch.where(inside[..., None], idx, torch.zeros_like(idx))
    flat = (idx[..., 0] * Y + idx[..., 1]) * Z + idx[..., 2]  # (B, S, N)
    values = torch.gather(occ.reshape(B, 1, -1).expand(-1, flat.shape[1], -1), 2, flat)
    values = torch.where(inside, values, torch.full_like(values, spec.free_class))
    return values.reshape(B, -1, X, Y, Z)


class CopyLast(nn.Module):
    """OccWorld's "Copy&Paste" row (its Table 1): every future frame is the last observed one; the
    trajectory keeps the last observed motion (constant velocity). Same ``forecast`` interface as
    :class:`~occworlds.models.WorldModel`, so :func:`~occworlds.evaluation.evaluate_forecasting` takes it."""

    name = "copy-last"
    # The fields of the window that evaluation passes to forecast() as keywords: the true future, which
    # a reference may read and a world model never gets.
    oracle_inputs: ClassVar[tuple[str, ...]] = ()

    def __init__(self, spec: OccupancySpec = OCC3D_NUSCENES) -> None:
        super().__init__()
        self.spec = spec

    @property
    def num_classes(self) -> int:
        return self.spec.num_classes

    def forecast(
        self,
        occ: torch.Tensor,
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        steps: int,
        *,
        future_commands: Literal["ground_truth", "hold"] = "ground_truth",
        ego2global: torch.Tensor | None = None,
    ) -> Forecast:
        check_occupancy(occ, num_classes=self.num_classes)
        check_ego(rel_poses, commands[:, : rel_poses.shape[1]])
        H = occ.shape[1]
        occupancy = self.future_occupancy(occ, steps, ego2global)  # (B, S, X, Y, Z)
        motion = rel_poses[:, -1:].expand(-1, steps, -1)  # (B, S, 2)
        future = (
            commands[:, H : H + steps]
            if future_commands == "ground_truth"
            else commands[:, H - 1 : H].expand(-1, steps, -1)
        )
        poses = motion[:, :, None].expand(-1, -1, 3, -1)  # every mode the same
        return Forecast(occupancy, motion.cumsum(1), poses, future, [])

    def future_occupancy(self, occ: torch.Tensor, steps: int, ego2global: torch.Tensor | None) -> torch.Tensor:
        """History ``(B, H, X, Y, Z)`` -> the `steps` future frames ``(B, S, X, Y, Z)``."""
        return occ[:, -1:].expand(-1, steps, *occ.shape[2:])


class CopyWarped(CopyLast):
    """The last observed frame warped into every future frame by the true ego motion (nearest voxel);
    cells that come into view are free (or the grid's edge, with ``outside="edge"``). Its occupancy
    uses the true future poses, an oracle on ego motion that no world model has; its trajectory is
    copy-last's constant velocity.

    ``forecast(..., ego2global=(B, H + S, 4, 4))``: the window's ego poses, history and future.
    """

    name = "copy-warped"
    oracle_inputs: ClassVar[tuple[str, ...]] = ("ego2global",)

    def __init__(self, spec: OccupancySpec = OCC3D_NUSCENES, outside: Literal["free", "edge"] = "free") -> None:
        super().__init__(spec)
        self.outside = outside

    def future_occupancy(self, occ: torch.Tensor, steps: int, ego2global: torch.Tensor | None) -> torch.Tensor:
        H = occ.shape[1]
        if ego2global is None or ego2global.dim() != 4 or ego2global.shape[1] < H + steps:
            got = None if ego2global is None else tuple(ego2global.shape)
            raise InputError(
                f"copy-warped needs ego2global (B, {H + steps}, 4, 4): the true ego poses of the {H} observed "
                f"and {steps} future frames, got {got}. evaluate_forecasting passes them from the scene index."
            )
        poses = ego2global.to(torch.float64)
        last_from_future = torch.linalg.inv(poses[:, H - 1 : H]) @ poses[:, H : H + steps]  # (B, S, 4, 4)
        return warp_occupancy(occ[:, -1], last_from_future, self.spec, self.outside)


BASELINES: dict[str, type[CopyLast]] = {cls.name: cls for cls in (CopyLast, CopyWarped)}
