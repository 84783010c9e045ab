"""How well a flow head reads what moves: its flow against the data's, on the evaluation's windows.

    python benchmarks/flow_head.py runs/synthetic-v1/seed-2/cascadeocc+flow-head/final
    python benchmarks/flow_head.py MODEL --data data/synthetic-v1/val --limit 40

A world model trained with ``flow_head`` (``benchmarks/moving_world.py --levers flow-head``) returns with
every forecast the flow of the frame before each forecast frame (``Forecast.flow``: the last observed
frame's first). On each window of 5 observed frames and 6 forecast ones, in the planned setting, this
compares it with the data's flow of the same frames on the finest token grid (``token_flow``: the mean
of each column's moving voxels): the end-point error in m/s over the tokens that hold a moving voxel
and over the rest, beside the error of saying nothing moves (the moving tokens' mean speed). Prints
one Markdown row per step; step 1 is the flow that ``copy_agents="flow"`` carries the agents at.
"""

from __future__ import annotations

import torch
from _learned_part import model_with

from occworlds.data import OccupancyWindows, collate_windows
from occworlds.ego import ego_steps
from occworlds.models.flow_head import token_flow

HISTORY, STEPS = 5, 6


def main() -> None:
    model, args = model_with("flow_head", __doc__)
    windows = OccupancyWindows(args.data, HISTORY + STEPS, mode="sequential", fields=("flow",))
    grid = model.tokenizer.scales[-1].grid
    errors = {key: torch.zeros(STEPS) for key in ("moving", "still", "zero")}
    counts = {key: torch.zeros(STEPS) for key in ("moving", "still")}
    for i in range(min(len(windows), args.limit or len(windows))):
        batch = collate_windows([windows[i]])
        poses = ego_steps(batch, model.pose_dims)
        history = {key: batch[key][:, :HISTORY] for key in model.observed_inputs}
        forecast = model.forecast(
            batch["occ"][:, :HISTORY].long(), poses[:, :HISTORY], batch["commands"], STEPS, **history
        )
        # (1, S, C, h, w): the frames before the forecast ones, the last observed first
        true, moving = token_flow(batch["flow"][:, HISTORY - 1 : HISTORY + STEPS - 1], grid)
        error = torch.linalg.vector_norm(forecast.flow - true, dim=2)[0]  # (S, h, w) m/s
        speed = torch.linalg.vector_norm(true, dim=2)[0]
        moving = moving[0]
        for key, where in (("moving", moving), ("still", ~moving)):
            errors[key] += (error * where).sum((1, 2))
            counts[key] += where.sum((1, 2))
        errors["zero"] += (speed * moving).sum((1, 2))
    print(f"{args.model} on {args.data}, planned: end-point error of the flow head's flow per token, m/s")
    print()
    print("| step | moving tokens | their error | saying nothing moves | still tokens' error |")
    print("|---|---|---|---|---|")
    for s in range(STEPS):
        n, m = counts["moving"][s].clamp_min(1), counts["still"][s].clamp_min(1)
        print(
            f"| {s + 1} | {int(counts['moving'][s])} | {errors['moving'][s] / n:.2f} | {errors['zero'][s] / n:.2f} "
            f"| {errors['still'][s] / m:.3f} |"
        )


if __name__ == "__main__":
    main()
