"""Where a world model loses to the copies: the evaluation's windows split by what the ego does next.

    python benchmarks/ego_events.py --model cascadeocc-tiny.synthetic

The synthetic traffic stops a vehicle before an intersection at random (30 % of approaches, for 1.5 to
5 s: ``occworlds.data.synthetic.traffic``), so no planner can foresee whether the ego will stop or when
it will start again, while copy-warped reads the true future poses. This splits the windows into those
where the ego stops within the forecast (over 1 m/s at the last observed step, under 0.3 m/s in a
forecast step), those where it starts (under 0.3 m/s, then over 1 m/s) and the rest, and scores the
model and both reference rows on each group: mIoU and IoU at 1 / 2 / 3 s, and the model's L2 against
the exact future.
"""

from __future__ import annotations

import argparse
import copy

from occworlds import from_pretrained
from occworlds.data import OccupancyWindows
from occworlds.evaluation import evaluate_forecasting, evaluate_references

HISTORY, FRAME_SECONDS = 5, 0.5
MOVING, STANDING = 1.0, 0.3  # m/s


def event(window: dict) -> str:
    """What the ego does in the forecast of one window: "stops", "starts" or "neither"."""
    speed = window["rel_poses"].norm(dim=-1) / FRAME_SECONDS  # (T,): the step out of each frame
    last, future = float(speed[HISTORY - 1]), speed[HISTORY:]
    if last > MOVING and float(future.min()) < STANDING:
        return "stops"
    if last < STANDING and float(future.max()) > MOVING:
        return "starts"
    return "neither"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="cascadeocc-tiny.synthetic", help="a trained world model")
    parser.add_argument("--data", default="data/synthetic-v1/val", help="a scene index (the validation split)")
    args = parser.parse_args()

    windows = OccupancyWindows(args.data, 11, mode="sequential")
    groups: dict[str, list[tuple[int, int]]] = {"stops": [], "starts": [], "neither": []}
    for item, place in enumerate(windows.windows):
        groups[event(windows[item])].append(place)
    model = from_pretrained(args.model).eval()
    print("| the ego | windows | row | mIoU 1 / 2 / 3 s | IoU 1 / 2 / 3 s | L2 1 / 2 / 3 s (m, exact) |")
    print("|---|---:|---|---|---|---|")
    for name, places in groups.items():
        if not places:
            continue
        group = copy.copy(windows)
        group.windows = places
        reports = [evaluate_forecasting(model, group, planning_target="exact", progress=False)]
        reports += evaluate_references(group, planning_target="exact", progress=False)
        for report in reports:
            row = {**report.forecast_row(), **report.planning.values}
            miou, iou, l2 = (
                " / ".join(f"{row[f'{m}_{h}']:.2f}" for h in ("1s", "2s", "3s")) for m in ("miou", "iou", "l2_at")
            )
            l2 = l2 if report is reports[0] else "-"  # the references do not plan
            print(f"| {name} | {len(places)} | {report.name} | {miou} | {iou} | {l2} |", flush=True)


if __name__ == "__main__":
    main()
