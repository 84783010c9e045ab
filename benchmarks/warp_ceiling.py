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
from occworlds.models.baselines import AgentsMoved, CopyLast, CopyWarped, Extrapolated
from occworlds.models.world_model import Forecast
from occworlds.tokenizers.base import Tokenizer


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
    rows = {
        "copy-warped: true SE(3) poses, nearest voxel, new cells free": CopyWarped(spec),
        "the same, new cells repeating the grid's edge": CopyWarped(spec, outside="edge"),
        "voxel shift by the true translation (no rotation), edge repeated": Shifted(spec),
        "voxel shift at constant velocity (the last observed step)": Shifted(spec, constant_velocity=True),
        "warp by the last observed step repeated, rotation included, edge repeated": Extrapolated(spec),
        "the same, the agents at their last observed step (past-motion)": AgentsMoved(
            Extrapolated(spec), name="past-motion"
        ),
        "copy-warped, the agents moved along their true futures": AgentsMoved(
            CopyWarped(spec), name="agents-true", constant_velocity=False
        ),
        "the same, the edge repeated": AgentsMoved(
            CopyWarped(spec, outside="edge"), name="agents-true-edge", constant_velocity=False
        ),
        "voxel shift by the true translation, the agents moved": AgentsMoved(
            Shifted(spec), name="shift-agents-true", constant_velocity=False
        ),
        "the same warp, edge repeated, the agents at constant velocity (warp+agents-cv)": AgentsMoved(
            CopyWarped(spec, outside="edge"), name="warp+agents-cv"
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
