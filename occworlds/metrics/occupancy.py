"""Occupancy IoU and mIoU exactly as OccWorld measures them (``utils/metric_util.py``).

- Counts are accumulated over the whole evaluation set, separately for each time step, and turned
  into IoU only at the end (dataset-level, not a mean of per-sample IoUs).
- mIoU is the mean over the semantic classes 0..16; the free class (17) is never averaged, but a voxel
  predicted free where the ground truth is class c is a false negative of c.
- A class with no ground-truth voxel at a step scores IoU 1 at that step, as OccWorld does. On a small
  set many classes are absent and inflate mIoU, so the scores also count them (``absent``) and give the
  mean over the classes present in the ground truth (``miou_present``).
- IoU is the binary IoU of "occupied" (any class but free) against free.
- The movable classes (:data:`MOVABLE_CLASSES`: the vehicles, the two-wheelers and pedestrians, where a
  world model earns its name) are scored apart, as Cam4DOcc scores its "general movable objects":
  ``movable_iou``, the binary IoU of all of them merged into one class against the rest (Cam4DOcc's
  GMO IoU), and ``movable_miou``, the mean IoU of each movable class present in the ground truth.
  Both are NaN at a step whose ground truth has no movable voxel (docs/evaluation.md).
- Nothing is ignored by default: every voxel counts. ``mask`` (e.g. Occ3D's ``mask_camera``) restricts
  the evaluation to visible voxels, Occ3D's convention, when asked for.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from ..errors import InputError

__all__ = [
    "MOVABLE_CLASSES",
    "OccupancyIoU",
    "OccupancyScores",
    "gather_scenes",
    "occupancy_counts",
    "scores_from_counts",
]

# Occ3D-nuScenes ids of the classes that move: bicycle, bus, car, construction vehicle, motorcycle,
# pedestrian, trailer, truck (Cam4DOcc's general movable objects; barriers and cones stand still).
MOVABLE_CLASSES = (2, 3, 4, 5, 6, 7, 9, 10)


@dataclass(frozen=True)
class OccupancyScores:
    """Percentages per time step."""

    miou: list[float]  # mean over semantic classes, per step
    iou: list[float]  # binary occupied-vs-free IoU, per step
    per_class: list[list[float]]  # [step][class] IoU of each semantic class (free excluded)
    absent: list[int] = field(default_factory=list)  # semantic classes without a ground-truth voxel, per step
    miou_present: list[float] = field(default_factory=list)  # mean over the classes present, per step
    movable_miou: list[float] = field(default_factory=list)  # mean over the movable classes present, per step
    movable_iou: list[float] = field(default_factory=list)  # movable classes merged, against the rest, per step


def occupancy_counts(confusion: torch.Tensor, free_class: int, movable: Sequence[int] = MOVABLE_CLASSES) -> np.ndarray:
    """(..., K, K) confusions (rows ground truth, columns prediction) -> (..., C + 2, 3) counts: for each
    semantic class (free left out), then for occupied-vs-free and for the `movable` classes merged
    against the rest, the voxels of the intersection, of the ground truth and of the prediction. All a
    dataset-level IoU needs, and what adds over scenes."""
    confusion = confusion.double()
    K = confusion.shape[-1]
    semantic = [c for c in range(K) if c != free_class]
    correct = confusion.diagonal(dim1=-2, dim2=-1)[..., semantic]
    truth, predicted = confusion.sum(-1)[..., semantic], confusion.sum(-2)[..., semantic]

    def merged(classes: Sequence[int]) -> torch.Tensor:  # (..., 3): the classes as one against the rest
        block = confusion[..., classes, :][..., :, classes].sum((-2, -1))
        return torch.stack([block, confusion[..., classes, :].sum((-2, -1)), confusion[..., classes].sum((-2, -1))], -1)

    rows = [torch.stack([correct, truth, predicted], -1), merged(semantic)[..., None, :]]
    rows.append(merged([c for c in movable if c < K and c != free_class])[..., None, :])
    return torch.cat(rows, -2).numpy()


def scores_from_counts(
    counts: np.ndarray, *, classes: int | None = None, movable: Sequence[int] = MOVABLE_CLASSES
) -> dict[str, np.ndarray]:
    """(..., C + 2, 3) counts (:func:`occupancy_counts`) -> percentages: ``per_class`` (..., C), ``miou``,
    ``iou``, ``miou_present``, ``absent``, ``movable_miou`` and ``movable_iou`` (...). A class without a
    ground-truth voxel scores 100, as in OccWorld; ``miou_present`` leaves those out, and the movable
    figures are NaN where no movable voxel is in the ground truth. `classes` (C) reads counts saved before
    the movable row (C + 1 rows: no ``movable_iou``); `movable` are the movable classes' rows among the
    C (for Occ3D's ids, with free last, the ids themselves). Leading axes are kept, so that one function
    scores a dataset and every bootstrap resample of it."""
    C = counts.shape[-2] - 2 if classes is None else classes
    correct, truth, predicted = counts[..., 0], counts[..., 1], counts[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(truth > 0, correct / np.maximum(truth + predicted - correct, 1), 1.0) * 100
    per_class, present = iou[..., :C], truth[..., :C] > 0
    count = present.sum(-1)
    moving = np.zeros(C, bool)
    moving[[c for c in movable if c < C]] = True
    moving_present = present & moving
    with np.errstate(invalid="ignore"):
        miou_present = np.where(count > 0, (per_class * present).sum(-1) / np.maximum(count, 1), np.nan)
        movable_count = moving_present.sum(-1)
        movable_miou = np.where(
            movable_count > 0, (per_class * moving_present).sum(-1) / np.maximum(movable_count, 1), np.nan
        )
    scores = {
        "per_class": per_class,
        "miou": per_class.mean(-1),
        "iou": iou[..., C],
        "miou_present": miou_present,
        "absent": (~present).sum(-1),
        "movable_miou": movable_miou,
    }
    if counts.shape[-2] > C + 1:
        scores["movable_iou"] = np.where(truth[..., C + 1] > 0, iou[..., C + 1], np.nan)
    return scores


class OccupancyIoU:
    """Accumulates a confusion matrix per time step (and per scene) and reports OccWorld's IoU and mIoU.

    >>> metric = OccupancyIoU(num_steps=6)
    >>> metric.update(pred, target, scenes=["scene-0061"])  # doctest: +SKIP  (B, 6, X, Y, Z) each
    >>> metric.compute().miou  # doctest: +SKIP

    Each scene's counts stay apart (:meth:`scene_counts`): windows of one scene move together, so an
    interval resamples scenes, not windows (:mod:`occworlds.metrics.intervals`).
    """

    def __init__(
        self, num_steps: int = 1, num_classes: int = 18, free_class: int = 17, movable: Sequence[int] = MOVABLE_CLASSES
    ) -> None:
        self.num_steps, self.num_classes, self.free_class = num_steps, num_classes, free_class
        self.movable = tuple(movable)
        self.reset()

    def reset(self) -> None:
        self.scenes: dict[str, torch.Tensor] = {}  # scene -> (T, K, K) confusion

    @property
    def confusion(self) -> torch.Tensor:
        """(T, K, K) over every scene."""
        total = torch.zeros(self.num_steps, self.num_classes, self.num_classes, dtype=torch.float64)
        return sum(self.scenes.values(), total)

    @torch.no_grad()
    def update(
        self,
        pred: torch.Tensor,
        target: torch.Tensor,
        mask: torch.Tensor | None = None,
        scenes: Sequence[str] | None = None,
    ) -> None:
        """Add ``(B, T, X, Y, Z)`` predictions and targets (T = num_steps); `mask` selects voxels to score;
        `scenes` names each sample's scene (default: one unnamed scene)."""
        if pred.shape != target.shape or pred.dim() != 5 or pred.shape[1] != self.num_steps:
            raise InputError(
                f"pred {tuple(pred.shape)} and target {tuple(target.shape)} "
                f"must both be (B, {self.num_steps}, X, Y, Z)."
            )
        if mask is not None and mask.shape != target.shape:
            raise InputError(f"mask {tuple(mask.shape)} must match target {tuple(target.shape)}.")
        B, K = pred.shape[0], self.num_classes
        scenes = [""] * B if scenes is None else list(scenes)
        if len(scenes) != B:
            raise InputError(f"scenes names {len(scenes)} scenes for a batch of {B}.")
        sample = torch.arange(B, device=pred.device).view(B, 1, 1, 1)
        for t in range(self.num_steps):
            p, g = pred[:, t].long(), target[:, t].long()
            if p.numel() and (min(int(p.min()), int(g.min())) < 0 or max(int(p.max()), int(g.max())) >= K):
                raise InputError(f"Class ids must lie in [0, {K - 1}] at step {t}.")
            cells = (sample * K * K + g * K + p).reshape(-1)  # one confusion per sample
            if mask is not None:
                cells = cells[mask[:, t].reshape(-1).bool()]
            counts = torch.bincount(cells, minlength=B * K * K).reshape(B, K, K).cpu().double()
            for b, scene in enumerate(scenes):
                if scene not in self.scenes:
                    self.scenes[scene] = torch.zeros(self.num_steps, K, K, dtype=torch.float64)
                self.scenes[scene][t] += counts[b]

    def scene_counts(self) -> tuple[list[str], np.ndarray]:
        """The scenes in the order first seen and their (G, T, C + 2, 3) counts (:func:`occupancy_counts`),
        gathered from every process under ``torch.distributed``."""
        scenes = gather_scenes(self.scenes)
        names = list(scenes)
        K = self.num_classes
        stacked = torch.stack([scenes[n] for n in names]) if names else torch.zeros(0, self.num_steps, K, K)
        return names, occupancy_counts(stacked, self.free_class, self.movable)

    @property
    def movable_rows(self) -> list[int]:
        """The movable classes' rows among the semantic classes of the counts (free left out)."""
        return [c - (c > self.free_class) for c in self.movable if c != self.free_class]

    def compute(self) -> OccupancyScores:
        """IoU and mIoU per step in percent, over every scene of every process (OccWorld reduces
        unconditionally, which crashes a single process: its issue #35)."""
        _, counts = self.scene_counts()
        scores = scores_from_counts(counts.sum(0), movable=self.movable_rows)
        return OccupancyScores(
            miou=scores["miou"].tolist(),
            iou=scores["iou"].tolist(),
            per_class=scores["per_class"].tolist(),
            absent=[int(a) for a in scores["absent"]],
            miou_present=scores["miou_present"].tolist(),
            movable_miou=scores["movable_miou"].tolist(),
            movable_iou=scores["movable_iou"].tolist(),
        )


def gather_scenes(scenes: dict[str, Any]) -> dict[str, Any]:
    """Per-scene sums (tensors or dicts of numbers) of every process under ``torch.distributed``, those
    of one scene seen by several processes added; `scenes` itself without it."""
    if not (dist.is_available() and dist.is_initialized()):
        return scenes
    parts: list[dict[str, Any]] = [{} for _ in range(dist.get_world_size())]
    dist.all_gather_object(parts, scenes)  # our own processes' sums, not a user's file
    merged: dict[str, Any] = {}
    for part in parts:
        for name, value in part.items():
            if name not in merged:
                merged[name] = value
            elif isinstance(value, dict):
                merged[name] = {k: merged[name].get(k, 0.0) + v for k, v in value.items()}
            else:
                merged[name] = merged[name] + value
    return merged
