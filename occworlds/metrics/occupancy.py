"""Occupancy IoU and mIoU exactly as OccWorld measures them (``utils/metric_util.py``).

- Counts are accumulated over the whole evaluation set, separately for each time step, and turned
  into IoU only at the end (dataset-level, not a mean of per-sample IoUs).
- mIoU is the mean over the semantic classes 0..16; the free class (17) is never averaged, but a voxel
  predicted free where the ground truth is class c is a false negative of c.
- A class with no ground-truth voxel at a step scores IoU 1 at that step, as OccWorld does. On a small
  set many classes are absent and inflate mIoU, so the scores also count them (``absent``) and give the
  mean over the classes present in the ground truth (``miou_present``).
- IoU is the binary IoU of "occupied" (any class but free) against free.
- Nothing is ignored by default: every voxel counts. ``mask`` (e.g. Occ3D's ``mask_camera``) restricts
  the evaluation to visible voxels, Occ3D's convention, when asked for.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.distributed as dist

__all__ = ["OccupancyIoU", "OccupancyScores", "iou_from_confusion"]


@dataclass(frozen=True)
class OccupancyScores:
    """Percentages per time step."""

    miou: list[float]  # mean over semantic classes, per step
    iou: list[float]  # binary occupied-vs-free IoU, per step
    per_class: list[list[float]]  # [step][class] IoU of each semantic class (free excluded)
    absent: list[int] = field(default_factory=list)  # semantic classes without a ground-truth voxel, per step
    miou_present: list[float] = field(default_factory=list)  # mean over the classes present, per step


def iou_from_confusion(confusion: torch.Tensor, classes: list[int]) -> torch.Tensor:
    """(K, K) confusion (rows ground truth, columns prediction) -> IoU of each class in `classes`.

    A class that never occurs in the ground truth gets IoU 1, as in OccWorld.
    """
    confusion = confusion.double()
    correct = confusion.diagonal()[classes]
    seen = confusion.sum(1)[classes]
    positive = confusion.sum(0)[classes]
    iou = correct / (seen + positive - correct).clamp_min(1)
    return torch.where(seen > 0, iou, torch.ones_like(iou))


class OccupancyIoU:
    """Accumulates a confusion matrix per time step and reports OccWorld's IoU and mIoU.

    >>> metric = OccupancyIoU(num_steps=6)
    >>> metric.update(pred, target)  # doctest: +SKIP  (B, 6, X, Y, Z) each
    >>> metric.compute().miou  # doctest: +SKIP
    """

    def __init__(self, num_steps: int = 1, num_classes: int = 18, free_class: int = 17) -> None:
        self.num_steps, self.num_classes, self.free_class = num_steps, num_classes, free_class
        self.semantic = [c for c in range(num_classes) if c != free_class]
        self.reset()

    def reset(self) -> None:
        self.confusion = torch.zeros(self.num_steps, self.num_classes, self.num_classes, dtype=torch.float64)

    @torch.no_grad()
    def update(self, pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Add ``(B, T, X, Y, Z)`` predictions and targets (T = num_steps); `mask` selects voxels to score."""
        if pred.shape != target.shape or pred.dim() != 5 or pred.shape[1] != self.num_steps:
            raise ValueError(
                f"pred {tuple(pred.shape)} and target {tuple(target.shape)} "
                f"must both be (B, {self.num_steps}, X, Y, Z)."
            )
        if mask is not None and mask.shape != target.shape:
            raise ValueError(f"mask {tuple(mask.shape)} must match target {tuple(target.shape)}.")
        K = self.num_classes
        for t in range(self.num_steps):
            p, g = pred[:, t].reshape(-1).long(), target[:, t].reshape(-1).long()
            if mask is not None:
                keep = mask[:, t].reshape(-1).bool()
                p, g = p[keep], g[keep]
            if p.numel() and (min(int(p.min()), int(g.min())) < 0 or max(int(p.max()), int(g.max())) >= K):
                raise ValueError(f"Class ids must lie in [0, {K - 1}] at step {t}.")
            counts = torch.bincount(g * K + p, minlength=K * K).reshape(K, K)
            self.confusion[t] += counts.to(self.confusion.device, torch.float64).cpu()

    def compute(self) -> OccupancyScores:
        """IoU and mIoU per step in percent, summed over processes under ``torch.distributed``."""
        confusion = self.confusion.clone()
        if dist.is_available() and dist.is_initialized():  # OccWorld reduces unconditionally (its issue #35)
            device = "cuda" if dist.get_backend() == "nccl" else "cpu"
            confusion = confusion.to(device)
            dist.all_reduce(confusion)
            confusion = confusion.cpu()
        miou, iou, per_class, absent, miou_present = [], [], [], [], []
        free = self.free_class
        for conf in confusion:
            class_iou = iou_from_confusion(conf, self.semantic)
            occ = self.semantic
            binary = torch.stack(  # rows ground truth, columns prediction; index 0 free, 1 occupied
                [
                    torch.stack([conf[free, free], conf[free, occ].sum()]),
                    torch.stack([conf[occ, free].sum(), conf[occ][:, occ].sum()]),
                ]
            )
            iou.append(100 * float(iou_from_confusion(binary, [1])[0]))
            miou.append(100 * float(class_iou.mean()))
            per_class.append([100 * float(v) for v in class_iou])
            present = conf.sum(1)[self.semantic] > 0
            absent.append(int((~present).sum()))
            miou_present.append(100 * float(class_iou[present].mean()) if present.any() else float("nan"))
        return OccupancyScores(miou=miou, iou=iou, per_class=per_class, absent=absent, miou_present=miou_present)
