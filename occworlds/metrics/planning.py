"""Planning metrics exactly as OccWorld measures them: ST-P3's code, as used in VAD.

OccWorld ``utils/metric_stp3.py`` and ``TransVQVAE.compute_planner_metric_stp3`` (commit 1ee7f77).
Everything is compared in the lidar frame of the *reference frame* (x right, y forward): the first
forecast frame, whose agents' boxes moved along their future trajectories make the obstacles. The
ground-truth ego trajectory runs from it over the next 6 frames, by one of two **planning targets**:

- ``occworld`` (OccWorld's, for comparability with published numbers): the cumulative sum of the next
  6 ``rel_poses``, each step in *its own* frame's axes, added without rotation. On a turn it drifts
  from the true path (on nuScenes-mini val by 0.10 / 0.60 / 1.49 m on average at 1 / 2 / 3 s, 7.26 m
  at most: ``benchmarks/planning_targets.py``), so its collisions compare a trajectory that is off on
  turns with boxes in the reference frame.
- ``exact``: the true future positions in the reference lidar frame, composed through every rotation
  (:func:`~occworlds.data.geometry.future_positions`; VAD's ``gt_ego_fut_trajs`` summed), the same
  frame as the boxes.

The models' planned trajectory is the cumulative sum of their per-step motions either way (OccWorld's).

- **L2**: Euclidean distance between the planned and the ground-truth positions.
- **Collision**: the ego box (4.084 x 1.85 m, its centre 0.5 m ahead of the trajectory point) against
  the vehicles and pedestrians, each rasterised at every future step (its box moved along its own
  future trajectory) into a 200 x 200 bird's-eye grid of 0.5 m over [-50, 50] m. Steps at which the
  ground-truth trajectory itself collides count as no collision (and stay in the denominator).
- Two conventions, both reported: **at t** (UniAD: the value at the step t seconds ahead; the headline
  of OccWorld's and CascadeOcc's tables) and **averaged up to t** (ST-P3 / VAD: the mean over the steps
  up to t; the dagger rows). Keys: ``l2_at_1s`` / ``l2_avg_1s``, ``collision_at_1s`` / ``collision_avg_1s``.
- Per-sample values are averaged over samples; "avg" is the mean of 1, 2 and 3 s. Collision rates are
  fractions here and percentages in reports.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import torch

from ..errors import InputError
from .occupancy import gather_scenes

__all__ = [
    "HUMAN_CLASSES",
    "PLANNING_TARGETS",
    "VEHICLE_CLASSES",
    "PlanningMetric",
    "PlanningScores",
    "PlanningTarget",
    "agent_occupancy",
    "ego_footprint",
    "fill_polygon",
    "ground_truth_trajectory",
    "occupancy_obstacles",
    "planning_means",
    "trajectory_collisions",
]

EGO_LENGTH, EGO_WIDTH = 4.084, 1.85
BEV_RANGE, BEV_RES, BEV_SIZE = 50.0, 0.5, 200
HORIZONS = (1, 2, 3)  # seconds; steps 2, 4, 6 at 2 Hz
# ST-P3's categories, as Occ3D classes: nuScenes vehicle.* (bicycle, bus, car, construction, motorcycle,
# trailer, truck; emergency vehicles are cars) and human.pedestrian.*.
VEHICLE_CLASSES = (2, 3, 4, 5, 6, 9, 10)
HUMAN_CLASSES = (7,)
PlanningTarget = Literal["occworld", "exact"]
PLANNING_TARGETS: tuple[str, ...] = get_args(PlanningTarget)


def ground_truth_trajectory(
    rel_poses: torch.Tensor,
    ego_future: torch.Tensor,
    ego_future_valid: torch.Tensor,
    reference: int,
    steps: int,
    target: PlanningTarget = "occworld",
) -> torch.Tensor:
    """(B, steps, 2) ground-truth positions from frame `reference` of a window, by a planning target.

    rel_poses (B, T, 2), ego_future (B, T, 6, 2) and ego_future_valid (B, T, 6) are a window's
    (:class:`~occworlds.data.OccupancyWindows`). Both targets need the frame ``reference + steps``,
    which sequential windows always have; a window that runs past its scene's end is refused, not
    scored as if the ego had stopped there.
    """
    if target not in PLANNING_TARGETS:
        raise InputError(f"Unknown planning target {target!r}; choose one of {', '.join(PLANNING_TARGETS)}.")
    if not 0 < steps <= ego_future.shape[2] or reference + steps > rel_poses.shape[1]:
        raise InputError(
            f"A {steps}-step target from frame {reference} needs steps <= {ego_future.shape[2]} and "
            f"frames up to {reference + steps}; the window has {rel_poses.shape[1]}."
        )
    if not bool(ego_future_valid[:, reference, :steps].all()):
        raise InputError(
            f"The window's future runs past its scene's end (frame {reference + steps} does not exist): "
            "evaluate on sequential OccupancyWindows, which end one frame before their scene."
        )
    if target == "exact":
        return ego_future[:, reference, :steps]
    return torch.cumsum(rel_poses[:, reference : reference + steps], 1)


_XY_SHIFT = 16  # OpenCV's fixed-point precision for polygon edges


def _clip_line(size: int, p: tuple[int, int], q: tuple[int, int]) -> tuple[bool, tuple[int, int], tuple[int, int]]:
    """Clip a segment to the image, with OpenCV ``clipLine``'s integer arithmetic."""
    (x1, y1), (x2, y2), last = p, q, size - 1

    def code(x: int, y: int) -> int:
        return (x < 0) + (x > last) * 2 + (y < 0) * 4 + (y > last) * 8

    c1, c2 = code(x1, y1), code(x2, y2)
    if (c1 & c2) == 0 and (c1 | c2) != 0:
        if c1 & 12:
            a = 0 if c1 < 8 else last
            x1, y1 = x1 + int((a - y1) * (x2 - x1) / (y2 - y1)), a
            c1 = (x1 < 0) + (x1 > last) * 2
        if c2 & 12:
            a = 0 if c2 < 8 else last
            x2, y2 = x2 + int((a - y2) * (x2 - x1) / (y2 - y1)), a
            c2 = (x2 < 0) + (x2 > last) * 2
        if (c1 & c2) == 0 and (c1 | c2) != 0:
            if c1:
                a = 0 if c1 == 1 else last
                x1, y1, c1 = a, y1 + int((a - x1) * (y2 - y1) / (x2 - x1)), 0
            if c2:
                a = 0 if c2 == 1 else last
                x2, y2, c2 = a, y2 + int((a - x2) * (y2 - y1) / (x2 - x1)), 0
    return (c1 | c2) == 0, (x1, y1), (x2, y2)


def _draw_line(mask: np.ndarray, p: tuple[int, int], q: tuple[int, int]) -> None:
    """An 8-connected line as OpenCV's ``Line`` draws it (clipped first, then Bresenham left to right)."""
    size = mask.shape[0]
    if not all(0 <= v < size for v in (*p, *q)):
        inside, p, q = _clip_line(size, p, q)
        if not inside:
            return
    (x1, y1), (x2, y2) = (p, q) if q[0] >= p[0] else (q, p)
    dx, dy, step_y = x2 - x1, abs(y2 - y1), -1 if y2 < y1 else 1
    major, minor = ((0, step_y), (1, 0)) if dy > dx else ((1, 0), (0, step_y))
    long, short = max(dx, dy), min(dx, dy)
    err, x, y = long - 2 * short, x1, y1
    for _ in range(long + 1):
        mask[y, x] = True
        diagonal = err < 0
        err += -2 * short + (2 * long if diagonal else 0)
        x, y = x + major[0] + (minor[0] if diagonal else 0), y + major[1] + (minor[1] if diagonal else 0)


def fill_polygon(corners: np.ndarray, size: int = BEV_SIZE) -> np.ndarray:
    """(size, size) bool mask of a polygon with integer (column, row) corners, by OpenCV ``fillPoly``'s
    rule: its edges drawn as 8-connected lines, and every scanline filled from the ceiling of the left
    edge to the floor of the right one in 16-bit fixed point.

    Identical to OpenCV for polygons inside the image (checked against OpenCV 5.1 on 12,000 random
    boxes); for polygons that cross the border OpenCV sometimes sets a few more pixels near it.
    """
    corners = np.asarray(corners, np.int64)
    mask = np.zeros((size, size), bool)
    edges = []
    for (x0, y0), (x1, y1) in zip(np.roll(corners, 1, axis=0).tolist(), corners.tolist()):
        _draw_line(mask, (x0, y0), (x1, y1))
        if y0 != y1:
            top, bottom, x_top = (y0, y1, x0) if y0 < y1 else (y1, y0, x1)
            num, den = (x1 - x0) << _XY_SHIFT, y1 - y0
            slope = abs(num) // abs(den) * (1 if (num >= 0) == (den > 0) else -1)  # C division
            edges.append((top, bottom, x_top << _XY_SHIFT, slope))
    if not edges:
        return mask
    for y in range(max(min(e[0] for e in edges), 0), min(max(e[1] for e in edges), size)):
        xs = sorted(x + (y - top) * slope for top, bottom, x, slope in edges if top <= y < bottom)
        for left, right in zip(xs[0::2], xs[1::2]):
            x_lo, x_hi = (left + (1 << _XY_SHIFT) - 1) >> _XY_SHIFT, right >> _XY_SHIFT
            if x_lo < size and x_hi >= 0:
                mask[y, max(x_lo, 0) : min(x_hi, size - 1) + 1] = True
    return mask


def _box_corners_pixels(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    """ST-P3's ``_get_poly_region_in_image``: corners of a lidar-frame box as rounded (column, row)."""
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array(
        [[length / 2, -length / 2, -length / 2, length / 2], [width / 2, width / 2, -width / 2, -width / 2]]
    )
    corners = np.array([[c, -s], [s, c]]) @ local + np.array([[x], [y]])  # (2, 4) lidar x, y
    # To the image: column from x, row from -y (forward up), cell centres at integers.
    column = (corners[0] + BEV_RANGE) / BEV_RES
    row = (-corners[1] + BEV_RANGE) / BEV_RES
    return np.round(np.stack([column, row], 1)).astype(np.int64)


def agent_occupancy(
    boxes: np.ndarray,
    classes: np.ndarray,
    fut_trajs: np.ndarray,
    fut_masks: np.ndarray,
    fut_yaws: np.ndarray,
    steps: int = 6,
) -> np.ndarray:
    """(steps, 200, 200) bool: vehicles and pedestrians of the reference frame at each future step.

    boxes (N, 7) x, y, z, length, width, height, yaw (lidar frame); classes (N,) Occ3D ids; fut_trajs
    (N, 6, 2) per-step offsets, fut_masks (N, 6), fut_yaws (N, 6) per-step heading changes.
    """
    occupancy = np.zeros((steps, BEV_SIZE, BEV_SIZE), bool)
    positions = boxes[:, None, :2] + np.cumsum(fut_trajs, 1)  # (N, 6, 2)
    headings = boxes[:, None, 6] + np.cumsum(fut_yaws, 1)
    obstacle = np.isin(classes, VEHICLE_CLASSES + HUMAN_CLASSES)
    for t in range(steps):
        for i in np.nonzero(obstacle & (fut_masks[:, t] == 1))[0]:
            x, y = positions[i, t]
            corners = _box_corners_pixels(x, y, headings[i, t], boxes[i, 3], boxes[i, 4])
            occupancy[t] |= fill_polygon(corners)
    return occupancy


def ego_footprint() -> np.ndarray:
    """(32, 2) pixel offsets (row, column) of the ego box, as ST-P3's ``evaluate_single_coll`` builds
    them with ``skimage.draw.polygon``: pixels whose centres lie inside, before the flip of the rows."""
    first = np.array([-EGO_LENGTH / 2 + 0.5, EGO_LENGTH / 2 + 0.5])  # along the heading, 0.5 m ahead
    second = np.array([-EGO_WIDTH / 2, EGO_WIDTH / 2])
    start = -BEV_RANGE + BEV_RES / 2
    rows = np.arange(int(np.ceil((first[0] - start) / BEV_RES)), int(np.floor((first[1] - start) / BEV_RES)) + 1)
    cols = np.arange(int(np.ceil((second[0] - start) / BEV_RES)), int(np.floor((second[1] - start) / BEV_RES)) + 1)
    r, c = np.meshgrid(rows, cols, indexing="ij")
    return np.stack([r.ravel(), c.ravel()], 1).astype(np.float64)


_FOOTPRINT = ego_footprint()


def trajectory_collisions(trajectory: np.ndarray, occupancy: np.ndarray) -> np.ndarray:
    """(S,) bool: does the ego box at each point of a (S, 2) lidar-frame trajectory touch `occupancy` (S, 200, 200)?"""
    shifted = _FOOTPRINT[None] + trajectory[:, None, ::-1] / BEV_RES  # (S, 32, 2): (y, x) in pixels, as ST-P3
    rows = np.clip((BEV_SIZE - shifted[..., 0]).astype(np.int32), 0, BEV_SIZE - 1)
    cols = np.clip(shifted[..., 1].astype(np.int32), 0, BEV_SIZE - 1)
    steps = np.arange(len(trajectory))[:, None]
    return occupancy[steps, rows, cols].any(1)


def occupancy_obstacles(
    semantics: np.ndarray,
    lidar_from_frames: np.ndarray,
    lidar2ego: np.ndarray,
    voxel_size: float,
    classes: tuple[int, ...] = VEHICLE_CLASSES + HUMAN_CLASSES,
) -> np.ndarray:
    """(S, 200, 200) bool obstacles from occupancy instead of boxes: the columns of (S, X, Y, Z) future
    frames (each in its own ego frame) that hold a dynamic class, moved into the reference lidar frame by
    `lidar_from_frames` (S, 4, 4: reference lidar from each frame's ego). For data without boxes; its
    collision rates are a different metric from the box-based ones."""
    S, X, Y, _ = semantics.shape
    occupancy = np.zeros((S, BEV_SIZE, BEV_SIZE), bool)
    for t in range(S):
        i, j = np.nonzero(np.isin(semantics[t], classes).any(-1))
        points = np.stack(
            [
                (i + 0.5) * voxel_size - X * voxel_size / 2,
                (j + 0.5) * voxel_size - Y * voxel_size / 2,
                np.zeros(len(i)),
                np.ones(len(i)),
            ],
            1,
        )
        lidar = points @ lidar_from_frames[t].T
        col = np.floor((lidar[:, 0] + BEV_RANGE) / BEV_RES).astype(int)
        row = np.floor((BEV_RANGE - lidar[:, 1]) / BEV_RES).astype(int)
        keep = (col >= 0) & (col < BEV_SIZE) & (row >= 0) & (row < BEV_SIZE)
        occupancy[t, row[keep], col[keep]] = True
    return occupancy


@dataclass(frozen=True)
class PlanningScores:
    """Dataset means; collision rates as fractions. 'at' = UniAD style, 'avg' = ST-P3 / VAD style."""

    values: dict[str, float]
    samples: int

    def __getitem__(self, key: str) -> float:
        return self.values[key]


class PlanningMetric:
    """Accumulates OccWorld's per-sample planning metrics over a dataset, each scene's sums apart (the
    bootstrap over scenes resamples them: :mod:`occworlds.metrics.intervals`).

    >>> metric = PlanningMetric()
    >>> metric.update(planned, truth, obstacles, scene="scene-0061")  # doctest: +SKIP  (6, 2), (6, 2), (6, 200, 200)
    >>> metric.compute().values["l2_at_3s"]  # doctest: +SKIP
    """

    def __init__(self, prefix: str = "") -> None:
        self.prefix = prefix
        self.reset()

    def reset(self) -> None:
        self.scenes: dict[str, dict[str, float]] = {}  # scene -> {metric: sum over its samples, "samples": n}

    def update(
        self,
        planned: np.ndarray | torch.Tensor,
        ground_truth: np.ndarray | torch.Tensor,
        occupancy: np.ndarray,
        scene: str = "",
    ) -> dict[str, float]:
        """Add one sample of `scene`: (6, 2) planned and ground-truth positions (cumulative, reference
        lidar frame) and (6, 200, 200) obstacles. Returns that sample's values."""
        planned, ground_truth = (
            np.asarray(torch.as_tensor(a).detach().cpu(), np.float64) for a in (planned, ground_truth)
        )
        if planned.shape != ground_truth.shape or planned.ndim != 2 or planned.shape[1] != 2:
            raise InputError(f"planned {planned.shape} and ground_truth {ground_truth.shape} must both be (S, 2).")
        if occupancy.shape[0] < planned.shape[0]:
            raise InputError(f"occupancy has {occupancy.shape[0]} steps for a trajectory of {planned.shape[0]}.")
        error = np.linalg.norm(planned - ground_truth, axis=-1)
        hit = trajectory_collisions(planned, occupancy) & ~trajectory_collisions(ground_truth, occupancy)
        sample = {}
        for seconds in HORIZONS:
            n = 2 * seconds
            if n > len(planned):
                continue
            sample[f"{self.prefix}l2_at_{seconds}s"] = float(error[n - 1])
            sample[f"{self.prefix}l2_avg_{seconds}s"] = float(error[:n].mean())
            sample[f"{self.prefix}collision_at_{seconds}s"] = float(hit[n - 1])
            sample[f"{self.prefix}collision_avg_{seconds}s"] = float(hit[:n].mean())
        sums = self.scenes.setdefault(scene, {"samples": 0.0})
        for key, value in sample.items():
            sums[key] = sums.get(key, 0.0) + value
        sums["samples"] += 1
        return sample

    def scene_sums(self) -> tuple[list[str], list[str], np.ndarray]:
        """The scenes in the order first seen, the metric keys, and (G, keys + 1) sums, the sample count
        last, gathered from every process under ``torch.distributed``."""
        scenes = gather_scenes(self.scenes)
        names = list(scenes)
        keys = sorted({k for sums in scenes.values() for k in sums if k != "samples"})
        rows = [[scenes[n].get(k, 0.0) for k in keys] + [scenes[n]["samples"]] for n in names]
        return names, keys, np.asarray(rows, np.float64).reshape(len(names), len(keys) + 1)

    def compute(self) -> PlanningScores:
        """Means over the samples of every process, with 1-3 s averages."""
        _, keys, sums = self.scene_sums()
        totals = sums.sum(0)
        values = {k: float(v) for k, v in planning_means(totals, keys, self.prefix).items()}
        return PlanningScores(values, int(totals[-1]))


def planning_means(sums: np.ndarray, keys: list[str], prefix: str = "") -> dict[str, np.ndarray]:
    """(..., keys + 1) sums, the sample count last (:meth:`PlanningMetric.scene_sums`) -> the means over
    samples of each key, with the mean of 1, 2 and 3 s of each metric; leading axes are kept (the
    bootstrap's resamples)."""
    count = np.maximum(sums[..., -1], 1.0)
    values = {k: sums[..., i] / count for i, k in enumerate(keys)}
    for name in ("l2_at", "l2_avg", "collision_at", "collision_avg"):
        parts = [values.get(f"{prefix}{name}_{s}s") for s in HORIZONS]
        if all(p is not None for p in parts):
            values[f"{prefix}{name}_mean"] = sum(parts) / len(parts)  # type: ignore[operator]
    return values
