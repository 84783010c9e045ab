"""Stage-1 reconstruction losses (OccWorld ``loss/recon_loss.py``): cross-entropy and Lovasz-softmax."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange

__all__ = ["lovasz_softmax", "voxel_cross_entropy"]


def voxel_cross_entropy(
    logits: torch.Tensor, labels: torch.Tensor, class_weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean cross-entropy of ``(..., K)`` logits against ``(...)`` labels; the free class included."""
    return F.cross_entropy(
        logits.reshape(-1, logits.shape[-1]).float(), labels.reshape(-1).long(), weight=class_weights
    )


def lovasz_softmax(probs: torch.Tensor, labels: torch.Tensor, bins: int = 4096) -> torch.Tensor:
    """Lovasz-softmax loss (Berman et al., CVPR 2018) over the classes present in `labels`, as OccWorld's
    ``lovasz_softmax(probas, labels, classes='present')``.

    `probs` ``(..., K)`` class probabilities, `labels` ``(...)`` ids. The loss is the Lovasz extension of
    the Jaccard loss: errors sorted in decreasing order, each weighted by the Jaccard increment at its
    rank. Instead of sorting the P errors of every class (the reference's cost, O(P log P), a third of a
    tokenizer's training step on a CPU), the errors fall into `bins` buckets and the increments are
    computed bucket by bucket, every error of a bucket taking the bucket's mean increment: that is the
    loss of the sorted errors with ties broken evenly, and it differs from the reference by less than
    ``1 / bins`` (the widest tie), with the reference's gradient up to the order inside a bucket.
    """
    num_classes = probs.shape[-1]
    probs = rearrange(probs, "... k -> (...) k").float()
    labels = labels.reshape(-1).long()
    present = torch.bincount(labels, minlength=num_classes).nonzero()[:, 0]  # (C,)
    if not len(present):
        return probs.sum() * 0.0
    C = len(present)
    fg = labels[None] == present[:, None]  # (C, P)
    errors = (fg.float() - probs.t()[present]).abs()  # (C, P)
    with torch.no_grad():
        # Bucket 0 holds the largest errors, so that running sums over buckets follow the sorted order.
        bucket = (bins - 1) - (errors * bins).long().clamp_(max=bins - 1)
        slot = (bucket + bins * torch.arange(C, device=errors.device)[:, None]).reshape(-1)  # (C * P,)
        counts = torch.bincount(slot, minlength=C * bins).view(C, bins).float()
        hits = torch.bincount(slot, weights=fg.reshape(-1).float(), minlength=C * bins).view(C, bins)
        gts = hits.sum(1, keepdim=True)
        jaccard = 1.0 - (gts - hits.cumsum(1)) / (gts + (counts - hits).cumsum(1)).clamp_min(1e-12)
        increment = torch.diff(jaccard, dim=1, prepend=jaccard.new_zeros(C, 1))  # the Lovasz gradient
        weight = (increment / counts.clamp_min(1)).reshape(-1)[slot].view(C, -1)
    return (errors * weight).sum(1).mean()
