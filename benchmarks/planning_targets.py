"""How far OccWorld's planning target is from the ego's true path, on real poses.

    python benchmarks/planning_targets.py                       # nuScenes-mini val, from ../shared
    python benchmarks/planning_targets.py --infos nuscenes_infos_val_temporal_v3_scene.pkl

OccWorld's ground-truth trajectory is the cumulative sum of the next 6 ``rel_poses``, each in its own
frame's axes and added without rotation; the ``exact`` target composes the poses
(:func:`occworlds.metrics.planning.ground_truth_trajectory`). For every frame with 6 future frames
this prints the distance between the two at 1 / 2 / 3 s (mean and largest), and how far the exact
target is from the info file's own ``gt_ego_fut_trajs`` summed, where the file has them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from occworlds.data.geometry import future_positions
from occworlds.data.infos import index_from_infos, load_infos, scenes_of
from occworlds.metrics.planning import HORIZONS, ground_truth_trajectory

SHARED_INFOS = Path(__file__).resolve().parents[1] / "../shared/data/nuscenes_mini_infos/nuscenes_mini_infos_val.pkl"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--infos", type=Path, default=SHARED_INFOS, help="an OccWorld or VAD info pickle")
    args = parser.parse_args()
    infos = load_infos(args.infos)
    index = index_from_infos(infos, args.infos.parent)
    gaps, file_gaps = [], []
    for scene, (_, _, frames) in zip(index.scenes, scenes_of(infos)):
        positions, valid = future_positions(scene.arrays["ego2global"] @ scene.arrays["lidar2ego"])
        window = [torch.from_numpy(a)[None] for a in (scene.arrays["rel_poses"], positions, valid)]  # one scene
        for t in np.nonzero(valid.all(1))[0]:
            exact, approx = (ground_truth_trajectory(*window, int(t), 6, target)[0] for target in ("exact", "occworld"))
            gaps.append((exact - approx).norm(dim=-1).numpy())
            if "gt_ego_fut_trajs" in frames[t]:
                summed = np.cumsum(np.asarray(frames[t]["gt_ego_fut_trajs"], np.float64), 0)
                file_gaps.append(np.abs(exact.numpy() - summed).max())
    gaps = np.stack(gaps)  # (frames, 6)
    print(f"{args.infos.name}: {len(index.scenes)} scenes, {len(gaps)} frames with 6 future frames\n")
    print("| occworld target vs exact | " + " | ".join(f"{s} s" for s in HORIZONS) + " |")
    print("|---|" + "---:|" * len(HORIZONS))
    for name, reduce in (("mean (m)", np.mean), ("largest (m)", np.max)):
        print(f"| {name} | " + " | ".join(f"{reduce(gaps[:, 2 * s - 1]):.2f}" for s in HORIZONS) + " |")
    if file_gaps:
        print(f"\nexact vs the file's gt_ego_fut_trajs summed: largest difference {max(file_gaps):.1e} m")


if __name__ == "__main__":
    main()
