"""Reference points that learn nothing, to read a world model's numbers against.

- :class:`CopyLast`, OccWorld's "Copy&Paste": every future frame is the last observed one.
- :class:`CopyWarped`: the last observed frame moved into each future frame's ego grid with the true
  future ego poses, so the static world stays where it is while the ego drives through it. Cells that
  come into view (outside the last frame's grid) are free; a world model can beat the warp there.
- ``past-motion``: the strongest copy that knows only the past: the ego's last observed step repeated,
  rotation included (:class:`Extrapolated`), and every other agent moved at the step it was last seen
  making (:class:`AgentsMoved`), the grid's edge repeated into the cells coming into view. The row a
  world model must beat in the planned setting.
- ``warp+agents-cv``: the true future ego poses (the edge repeated) and the agents at their last
  observed step: the row to beat in the ground-truth-trajectory setting (DOME's and COME's), where the
  model is given the ego's future too.

Both plan at constant velocity (the last observed motion): the warp knows the true future ego motion,
and a trajectory taken from it would be the ground truth, not a reference.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar, Literal

import torch
from torch import nn

from ..contract import OCC3D_NUSCENES, OccupancySpec, check_ego, check_occupancy
from ..errors import InputError
from .agent_forecaster import AgentForecaster
from .agent_motion import move_agents, observed_steps
from .world_model import Forecast

__all__ = ["BASELINES", "AgentsMoved", "CopyLast", "CopyWarped", "Extrapolated", "warp_occupancy"]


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
    # The fields of the window that evaluation passes to forecast() as keywords, which a reference may
    # read and a world model never gets (the true future, or the boxes of the other agents).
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


class Extrapolated(CopyWarped):
    """The last frame warped by the last observed ego step repeated, rotation included (constant
    velocity and yaw rate in SE(3)), the grid's edge repeated: no oracle, only the observed poses."""

    name = "copy-extrapolated"

    def __init__(self, spec: OccupancySpec = OCC3D_NUSCENES) -> None:
        super().__init__(spec, outside="edge")

    def future_occupancy(self, occ: torch.Tensor, steps: int, ego2global: torch.Tensor | None) -> torch.Tensor:
        H, poses = occ.shape[1], ego2global.to(torch.float64)
        step = torch.linalg.inv(poses[:, H - 2]) @ poses[:, H - 1]  # (B, 4, 4): frame H-1 in frame H-2
        last_from_future = torch.stack([torch.linalg.matrix_power(step, s + 1) for s in range(steps)], 1)
        return warp_occupancy(occ[:, -1], last_from_future, self.spec, outside="edge")


class AgentsMoved(CopyLast):
    """A copying `row` run on the last frame with its other agents first moved (:func:`.agent_motion.move_agents`):
    at the step each was last seen making (`constant_velocity`, past information only), along a trained
    agent forecaster's forecast from the same boxes (`forecaster`: what it is worth inside the copy,
    ``benchmarks/agent_forecaster.py``), or along their true futures (an oracle on the other agents,
    ``benchmarks/warp_ceiling.py``'s ceiling)."""

    oracle_inputs: ClassVar[tuple[str, ...]] = ("ego2global", "agents", "lidar2ego")

    def __init__(
        self, row: CopyLast, *, name: str, constant_velocity: bool = True, forecaster: AgentForecaster | None = None
    ) -> None:
        super().__init__(row.spec)
        self.row, self.name, self.constant_velocity, self.forecaster = row, name, constant_velocity, forecaster

    def forecast(
        self, occ: torch.Tensor, rel_poses: torch.Tensor, commands: torch.Tensor, steps: int, **kw: object
    ) -> Forecast:
        agents, lidar2ego = kw.pop("agents"), kw.pop("lidar2ego")
        H = occ.shape[1]
        if self.forecaster is not None:
            last = self.forecaster.forecast(agents, H, kw["ego2global"], lidar2ego)
        elif self.constant_velocity:
            last = observed_steps(agents, H, kw["ego2global"], lidar2ego)
        else:
            last = {k: v[:, H - 1] for k, v in agents.items()}
        moved = move_agents(occ[:, -1], last, steps, self.spec, lidar2ego[:, H - 1])
        # Step s: the last frame with its agents where they stand at s, moved by the row to s. The row's
        # trajectory does not depend on the frame, so any of these forecasts carries it.
        forecasts = [
            self.row.forecast(torch.cat([occ[:, :-1], moved[:, s : s + 1]], 1), rel_poses, commands, steps, **kw)
            for s in range(steps)
        ]
        frames = [f.occupancy[:, s] for s, f in enumerate(forecasts)]
        return forecasts[0]._replace(occupancy=torch.stack(frames, 1))


# Every reference row by name, built from the grid's spec.
BASELINES: dict[str, Callable[[OccupancySpec], CopyLast]] = {
    CopyLast.name: CopyLast,
    CopyWarped.name: CopyWarped,
    "past-motion": lambda spec: AgentsMoved(Extrapolated(spec), name="past-motion"),
    "warp+agents-cv": lambda spec: AgentsMoved(CopyWarped(spec, outside="edge"), name="warp+agents-cv"),
}
