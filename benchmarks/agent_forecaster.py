"""What a world model's agent forecaster is worth: its forecasts against the last step repeated, alone and
inside the strongest copy.

    python benchmarks/agent_forecaster.py runs/synthetic-v1/seed-0/occworld-timemixer+agent-forecast/final
    python benchmarks/agent_forecaster.py MODEL --data data/synthetic-v1/val --limit 40

A world model trained with ``agent_forecaster`` (``benchmarks/moving_world.py --levers agent-forecast``)
forecasts every agent of the last observed frame from the boxes of the observed ones
(``models.agent_forecaster``). On each window of 5 observed frames and 6 forecast ones this prints, per
step, the average displacement error (m) of its forecast and of the last observed step repeated (what
``copy_agents="last_step"`` and the references move the agents by), over the agents that move (more
than 0.5 m over their future) and over all; then the ``warp+agents-cv`` reference (the true-pose warp,
the agents at their last step) beside the same copy with the agents moved along the forecaster's
forecast: what the forecast is worth in the occupancy, without the scene forecast around it.
"""

from __future__ import annotations

import torch
from _learned_part import model_with

from occworlds.contract import OccupancySpec
from occworlds.data import OccupancyWindows, collate_windows
from occworlds.evaluation import evaluate_forecasting
from occworlds.models.agent_motion import observed_steps
from occworlds.models.baselines import BASELINES, AgentsMoved, CopyWarped

HISTORY, STEPS = 5, 6
MOVING_METRES = 0.5  # an agent "moves" when its true future path is longer than this


@torch.no_grad()
def displacement_errors(model, windows: OccupancyWindows, limit: int) -> dict[str, torch.Tensor]:
    """(S,) mean displacement error per step of the forecaster and of the last step repeated, over the
    moving agents and all, with their counts."""
    sums = {f"{who}/{which}": torch.zeros(STEPS) for who in ("forecast", "last step") for which in ("moving", "all")}
    counts = {which: torch.zeros(STEPS) for which in ("moving", "all")}
    for i in range(limit):
        batch = collate_windows([windows[i]])
        agents, poses = batch["agents"], (batch["ego2global"], batch["lidar2ego"])
        truth = {k: v[:, HISTORY - 1] for k, v in agents.items()}
        alive = truth["valid"][..., None] & (truth["box_fut_masks"].cumprod(-1) > 0)  # (1, N, S)
        path = (truth["box_fut_trajs"].norm(dim=-1) * alive).sum(-1, keepdim=True)  # (1, N, 1) metres
        forecasts = {
            "forecast": model.agent_forecaster.forecast(agents, HISTORY, *poses),
            "last step": observed_steps(agents, HISTORY, *poses),
        }
        for which, where in (("moving", alive & (path > MOVING_METRES)), ("all", alive)):
            counts[which] += where.sum((0, 1))
            for who, forecast in forecasts.items():
                error = (forecast["box_fut_trajs"].cumsum(2) - truth["box_fut_trajs"].cumsum(2)).norm(dim=-1)
                sums[f"{who}/{which}"] += (error * where).sum((0, 1))
    return {key: value / counts[key.split("/")[1]].clamp_min(1) for key, value in sums.items()} | counts


def main() -> None:
    model, args = model_with("agent_forecaster", __doc__)
    windows = OccupancyWindows(args.data, HISTORY + STEPS, mode="sequential")
    limit = min(len(windows), args.limit or len(windows))
    errors = displacement_errors(model, windows, limit)
    print(f"{args.model} on {args.data} ({limit} windows): average displacement error of the agents, m")
    print()
    print("| step | moving agents | forecast | last step repeated | all agents | forecast | last step repeated |")
    print("|---|---|---|---|---|---|---|")
    for s in range(STEPS):
        cells = [
            f"{int(errors['moving'][s])}",
            f"{errors['forecast/moving'][s]:.2f}",
            f"{errors['last step/moving'][s]:.2f}",
        ]
        cells += [f"{int(errors['all'][s])}", f"{errors['forecast/all'][s]:.2f}", f"{errors['last step/all'][s]:.2f}"]
        print(f"| {s + 1} | " + " | ".join(cells) + " |")
    spec = OccupancySpec.from_grid(windows.index.grid)
    rows = {
        "warp+agents-cv": BASELINES["warp+agents-cv"](spec),
        "warp+agents-forecast": AgentsMoved(
            CopyWarped(spec, outside="edge"), name="warp+agents-forecast", forecaster=model.agent_forecaster
        ),
    }
    print()
    print("| copy (true ego poses, edge repeated) | mIoU 1 / 2 / 3 s | IoU 1 / 2 / 3 s | movable mIoU 1 / 2 / 3 s |")
    print("|---|---|---|---|")
    for name, row in rows.items():
        scores = evaluate_forecasting(row, windows, limit=limit, progress=False, name=name).to_dict()["forecasting"]
        cells = [" / ".join(f"{scores[key][s]:.2f}" for s in (1, 3, 5)) for key in ("miou", "iou", "movable_miou")]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
