"""How far copying can go: the copy-warped reference row taken apart, on the evaluation's windows.

    python benchmarks/warp_ceiling.py --tokenizer runs/synthetic-v1/seed-0/tokenizer-vqvae/final
    python benchmarks/warp_ceiling.py                  # without the rows that need a tokenizer
    python benchmarks/warp_ceiling.py --model cascadeocc-tiny.synthetic   # + what a model's plan alone buys

Every row moves the last observed frame into the future frames and forecasts nothing else. From the
copy-warped row (true SE(3) ego poses, nearest voxel, cells coming into view free; then the same with
the grid's edge repeated into them, as the models' motion compensation does) each next row takes away
one thing a token world model does not have: the rotation (OccWorld's ``rel_poses`` carry none), the true future
(constant velocity instead), voxel precision (the frame through the tokenizer; then moved in token
space, whole tokens at a time). The rows "the agents moved" add instead what no copy has: the last
frame's agents carried along their true futures (their boxes' offsets and turns), so the distance to
them is what forecasting the other agents can add. With ``--model``, two more rows read a trained world
model against it: its forecast, and the last frame shifted by the model's own planned trajectory, which
separates what its planner buys from what its scene forecast adds. Prints one Markdown row per
variant, mIoU and IoU at 1 / 2 / 3 s.
"""

from __future__ import annotations

import argparse

import torch

from occworlds import from_pretrained
from occworlds.contract import OccupancySpec
from occworlds.data import OccupancyWindows
from occworlds.ego import compose_steps, move_ids
from occworlds.evaluation import evaluate_forecasting
from occworlds.models import WorldModel
from occworlds.models.baselines import CopyLast, CopyWarped, warp_occupancy
from occworlds.models.world_model import Forecast
from occworlds.tokenizers.base import Tokenizer
from occworlds.tokenizers.motion import OCC3D_DYNAMIC


class Shifted(CopyWarped):
    """The last frame moved by the ego translation only (nearest cell, the edge repeated): the true
    future one, or the last observed step repeated (`constant_velocity`); voxel by voxel, through a
    `tokenizer`, or token by token (`in_tokens`)."""

    def __init__(
        self,
        spec: OccupancySpec,
        *,
        constant_velocity: bool = False,
        tokenizer: Tokenizer | None = None,
        in_tokens: bool = False,
    ) -> None:
        super().__init__(spec)
        self.constant_velocity, self.tokenizer, self.in_tokens = constant_velocity, tokenizer, in_tokens

    def future_occupancy(self, occ: torch.Tensor, steps: int, ego2global: torch.Tensor | None) -> torch.Tensor:
        H, (X, Y) = occ.shape[1], occ.shape[2:4]
        poses = ego2global.to(torch.float64)
        if self.constant_velocity:
            last_step = (torch.linalg.inv(poses[:, H - 2]) @ poses[:, H - 1])[:, None, :2, 3]  # (B, 1, 2)
            offset = last_step * torch.arange(1, steps + 1, dtype=torch.float64)[None, :, None]
        else:
            offset = (torch.linalg.inv(poses[:, H - 1 : H]) @ poses[:, H : H + steps])[..., :2, 3]  # (B, S, 2)
        rel_poses = torch.stack([-offset[..., 1], offset[..., 0]], -1).float()  # ego (forward, left) -> lidar axes
        if self.in_tokens:
            extent = (X * self.spec.voxel_size, Y * self.spec.voxel_size)
            tokens = [t.expand(-1, steps, -1, -1) for t in self.tokenizer.encode(occ[:, -1:])]
            moved = [move_ids(t[:, :, None], rel_poses, extent)[:, :, 0] for t in tokens]
            return self.tokenizer.decode(moved).argmax(-1)
        moved = shift(occ[:, -1], rel_poses, self.spec)
        if self.tokenizer is not None:
            return self.tokenizer.decode(self.tokenizer.encode(moved)).argmax(-1)
        return moved


class Extrapolated(CopyWarped):
    """The last frame warped by the last observed ego step repeated, rotation included (constant
    velocity and yaw rate in SE(3)), the grid's edge repeated: no oracle, only the observed poses."""

    def future_occupancy(self, occ: torch.Tensor, steps: int, ego2global: torch.Tensor | None) -> torch.Tensor:
        H, poses = occ.shape[1], ego2global.to(torch.float64)
        step = torch.linalg.inv(poses[:, H - 2]) @ poses[:, H - 1]  # (B, 4, 4): frame H-1 in frame H-2
        last_from_future = torch.stack([torch.linalg.matrix_power(step, s + 1) for s in range(steps)], 1)
        return warp_occupancy(occ[:, -1], last_from_future, self.spec, outside="edge")


class PlanShifted(CopyLast):
    """The last frame shifted by a world model's own planned trajectory, with that plan: no oracle,
    and no scene forecast either, so the model's forecast is worth its cost only where it beats this."""

    name = "plan-shifted"  # not copy-last's, which it would inherit

    def __init__(self, model: WorldModel) -> None:
        super().__init__(model.occupancy)
        self.model, self.pose_dims = model, model.pose_dims  # turned as well where the model plans turns

    def forecast(
        self, occ: torch.Tensor, rel_poses: torch.Tensor, commands: torch.Tensor, steps: int, **kw
    ) -> Forecast:
        planned = self.model.forecast(occ, rel_poses, commands, steps, **kw)
        chosen = (planned.poses * planned.commands[..., None]).sum(2)  # (B, S, P): from each forecast frame on
        # Into forecast frame s: the last observed step (known, as in the rollout), then the planned ones.
        into = torch.cat([rel_poses[:, -1:].to(chosen.dtype), chosen[:, :-1]], 1)
        return planned._replace(occupancy=shift(occ[:, -1], compose_steps(into), self.spec))


class AgentsMoved(CopyWarped):
    """A row (:class:`CopyWarped` or :class:`Shifted`) on the last frame with its agents first moved
    along their true futures (:func:`move_agents`): an oracle on the other agents' motion as well, so
    the distance from the row to this one is what forecasting the agents can add to copying. With
    `constant_velocity` each agent repeats instead its last observed step (:func:`observed_steps`): what
    a forecaster that learned constant velocity for the other agents could add."""

    oracle_inputs = ("ego2global", "agents")

    def __init__(self, row: CopyWarped, lidar2ego: torch.Tensor, *, constant_velocity: bool = False) -> None:
        super().__init__(row.spec)
        self.row, self.lidar2ego, self.constant_velocity = row, lidar2ego, constant_velocity
        self.name = f"{row.name} + agents"

    def forecast(self, occ: torch.Tensor, rel_poses: torch.Tensor, commands: torch.Tensor, steps: int, **kw):
        H, agents = occ.shape[1], kw.pop("agents")
        last = {k: v[:, H - 1] for k, v in agents.items()}
        if self.constant_velocity:
            last = observed_steps(agents, H, kw["ego2global"], self.lidar2ego)
        moved = move_agents(occ[:, -1], last, steps, self.spec, self.lidar2ego)
        out = self.row.forecast(occ, rel_poses, commands, steps, **kw)
        frames = [  # step s: the frame whose agents stand where they are at s, moved by the row to s
            self.row.forecast(
                torch.cat([occ[:, :-1], moved[:, s : s + 1]], 1), rel_poses, commands, steps, **kw
            ).occupancy[:, s]
            for s in range(steps)
        ]
        return out._replace(occupancy=torch.stack(frames, 1))


def observed_steps(
    agents: dict[str, torch.Tensor], H: int, ego2global: torch.Tensor, lidar2ego: torch.Tensor
) -> dict[str, torch.Tensor]:
    """The agents of the last observed frame H - 1 with their futures replaced by their last observed
    step repeated (its offset and heading change): past information only. An agent of frame H - 2 is
    the same as one of frame H - 1 where its first future offset lands within 0.5 m of it (in frame
    H - 1's lidar axes); an agent seen first at H - 1 stays where it is."""
    last = {k: v[:, H - 1].clone() for k, v in agents.items()}
    lidar = ego2global.double() @ lidar2ego.double()  # (B, T, 4, 4): each frame's lidar pose
    for b in range(last["boxes"].shape[0]):
        before = lidar[b, H - 1].inverse() @ lidar[b, H - 2]  # frame H - 2's lidar axes into H - 1's
        rotation, origin = before[:2, :2], before[:2, 3]
        seen = agents["valid"][b, H - 2] & (agents["box_fut_masks"][b, H - 2, :, 0] > 0)
        start = agents["boxes"][b, H - 2, seen, :2].double() @ rotation.T + origin  # (M, 2) in H - 1's axes
        landed = start + agents["box_fut_trajs"][b, H - 2, seen, 0].double() @ rotation.T
        turned = agents["box_fut_yaws"][b, H - 2, seen, 0]
        now = last["boxes"][b, :, :2].double()  # (N, 2)
        step, spin = torch.zeros_like(now), torch.zeros(now.shape[0])
        if len(start):
            gap, match = torch.cdist(now, landed).min(1)  # (N,)
            known = gap < 0.5
            step[known] = now[known] - start[match[known]]
            spin[known] = turned[match[known]].float()
        last["box_fut_trajs"][b] = step.float()[:, None].expand(-1, last["box_fut_trajs"].shape[2], -1)
        last["box_fut_yaws"][b] = spin[:, None].expand(-1, last["box_fut_yaws"].shape[2])
        last["box_fut_masks"][b] = 1.0
    return last


def move_agents(
    last: torch.Tensor, agents: dict[str, torch.Tensor], steps: int, spec: OccupancySpec, lidar2ego: torch.Tensor
) -> torch.Tensor:
    """The last frame (B, X, Y, Z) at each of `steps` future steps with its agents moved -> (B, S, X, Y, Z).

    `agents`: that frame's boxes (B, N, 7: x, y, z, length, width, height, yaw, lidar frame) with
    ``box_fut_trajs`` (B, N, 6, 2) per-step offsets, ``box_fut_masks``, ``box_fut_yaws`` and ``valid``.
    Every voxel of a movable class (``OCC3D_DYNAMIC``) in a box's footprint (0.2 m margin) is taken out,
    and put back moved with its box: the summed offsets and heading changes, about the box's centre.
    An agent whose future ends is left out. The frame stays in the last frame's ego grid.
    """
    B, X, Y = last.shape[:3]
    v, margin = spec.voxel_size, 0.2
    lo = torch.tensor(spec.point_cloud_range[:2], dtype=torch.float64)
    axes = [lo[d] + (torch.arange(n, dtype=torch.float64) + 0.5) * v for d, n in enumerate((X, Y))]
    centres = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1)  # (X, Y, 2) ego (forward, left)
    rotation, origin = lidar2ego[:2, :2].double(), lidar2ego[:2, 3].double()
    turn = torch.atan2(rotation[1, 0], rotation[0, 0])  # lidar heading -> ego heading
    movable = torch.zeros(spec.num_classes, dtype=torch.bool)
    movable[list(OCC3D_DYNAMIC)] = True
    size = torch.tensor([X, Y])
    out = last[:, None].repeat(1, steps, 1, 1, 1)
    for b in range(B):
        keep = agents["valid"][b]
        boxes = agents["boxes"][b][keep].double()
        centre = boxes[:, :2] @ rotation.T + origin  # (N, 2) ego
        heading = boxes[:, 6] + turn
        offset = agents["box_fut_trajs"][b][keep].double().cumsum(1) @ rotation.T  # (N, 6, 2) ego
        spin = agents["box_fut_yaws"][b][keep].double().cumsum(1)
        alive = agents["box_fut_masks"][b][keep].cumprod(1) > 0
        d = centres[None] - centre[:, None, None]  # (N, X, Y, 2)
        cos, sin = heading.cos()[:, None, None], heading.sin()[:, None, None]
        along, across = d[..., 0] * cos + d[..., 1] * sin, d[..., 1] * cos - d[..., 0] * sin
        inside = (along.abs() <= boxes[:, 3, None, None] / 2 + margin) & (
            across.abs() <= boxes[:, 4, None, None] / 2 + margin
        )
        member = inside[..., None] & movable[last[b].long()][None]  # (N, X, Y, Z)
        out[b] = last[b].masked_fill(member.any(0), spec.free_class)
        for i in range(len(boxes)):
            cells = member[i].nonzero()  # (K, 3)
            classes = last[b][cells[:, 0], cells[:, 1], cells[:, 2]]
            p = centres[cells[:, 0], cells[:, 1]] - centre[i]  # about the box's centre
            for s in torch.nonzero(alive[i])[:, 0].tolist():
                if s >= steps:
                    break
                c, n = spin[i, s].cos(), spin[i, s].sin()
                q = torch.stack([p[:, 0] * c - p[:, 1] * n, p[:, 0] * n + p[:, 1] * c], -1) + centre[i] + offset[i, s]
                ij = torch.floor((q - lo) / v).long()
                ok = ((ij >= 0) & (ij < size)).all(-1)
                out[b, s, ij[ok, 0], ij[ok, 1], cells[ok, 2]] = classes[ok]
    return out


def shift(last: torch.Tensor, offsets: torch.Tensor, spec: OccupancySpec) -> torch.Tensor:
    """A frame (B, X, Y, Z) moved to the nearest voxel into frames whose origins lie at `offsets`
    (B, S, 2), metres in its lidar axes, or (B, S, 3) with their headings, the edge repeated -> (B, S, X, Y, Z)."""
    X, Y = last.shape[1:3]
    frames = last[:, None].expand(-1, offsets.shape[1], -1, -1, -1).permute(0, 1, 4, 2, 3)  # Z as channels
    return move_ids(frames, offsets, (X * spec.voxel_size, Y * spec.voxel_size)).permute(0, 1, 3, 4, 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default="data/synthetic-v1/val", help="a scene index (the validation split)")
    parser.add_argument("--tokenizer", help="a trained tokenizer or world model, for the rows through tokens")
    parser.add_argument("--model", help="a trained world model: its forecast, and the last frame moved by its plan")
    parser.add_argument("--limit", type=int, help="evaluate only the first windows")
    args = parser.parse_args()

    windows = OccupancyWindows(args.data, 11, mode="sequential")
    spec = OccupancySpec.from_grid(windows.index.grid)
    lidar2ego = torch.from_numpy(windows.index.scenes[0].arrays["lidar2ego"][0])
    rows = {
        "copy-warped: true SE(3) poses, nearest voxel, new cells free": CopyWarped(spec),
        "the same, new cells repeating the grid's edge": CopyWarped(spec, outside="edge"),
        "voxel shift by the true translation (no rotation), edge repeated": Shifted(spec),
        "voxel shift at constant velocity (the last observed step)": Shifted(spec, constant_velocity=True),
        "warp by the last observed step repeated, rotation included, edge repeated": Extrapolated(spec),
        "copy-warped, the agents moved along their true futures": AgentsMoved(CopyWarped(spec), lidar2ego),
        "the same, the edge repeated": AgentsMoved(CopyWarped(spec, outside="edge"), lidar2ego),
        "voxel shift by the true translation, the agents moved": AgentsMoved(Shifted(spec), lidar2ego),
        "the same warp, edge repeated, the agents at constant velocity (their last observed step)": AgentsMoved(
            CopyWarped(spec, outside="edge"), lidar2ego, constant_velocity=True
        ),
    }
    if args.tokenizer:
        model = from_pretrained(args.tokenizer)
        tokenizer = getattr(model, "tokenizer", model).eval()
        rows["the true translation, through the tokenizer (encode, decode)"] = Shifted(spec, tokenizer=tokenizer)
        rows["the true translation in token space (nearest token)"] = Shifted(spec, tokenizer=tokenizer, in_tokens=True)
    if args.model:
        model = from_pretrained(args.model).eval()
        rows[f"{args.model}: its forecast"] = model
        rows[f"{args.model}: voxel shift by its own planned trajectory"] = PlanShifted(model)
    print("| | mIoU 1 / 2 / 3 s | IoU 1 / 2 / 3 s |\n|---|---|---|")
    for name, reference in rows.items():
        row = evaluate_forecasting(reference, windows, limit=args.limit, progress=False).forecast_row()
        miou, iou = (" / ".join(f"{row[f'{m}_{h}']:.2f}" for h in ("1s", "2s", "3s")) for m in ("miou", "iou"))
        print(f"| {name} | {miou} | {iou} |", flush=True)


if __name__ == "__main__":
    main()
