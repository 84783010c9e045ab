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


def lovasz_softmax(probs: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Lovasz-softmax loss (Berman et al., CVPR 2018) over the classes present in `labels`.

    `probs` ``(..., K)`` class probabilities, `labels` ``(...)`` ids. All classes are handled in one
    batched sort instead of a Python loop over classes; the value equals the reference
    ``lovasz_softmax(probas, labels, classes='present')`` that OccWorld uses.
    """
    probs = rearrange(probs, "... k -> (...) k").float()
    labels = labels.reshape(-1).long()
    num_classes = probs.shape[1]
    fg = F.one_hot(labels, num_classes).float()  # (P, K)
    present = fg.sum(0) > 0
    if not present.any():
        return probs.sum() * 0.0
    fg, probs = fg[:, present], probs[:, present]
    errors = (fg - probs).abs()
    errors_sorted, order = errors.sort(0, descending=True)
    fg_sorted = fg.gather(0, order)
    gts = fg_sorted.sum(0)
    intersection = gts - fg_sorted.cumsum(0)
    union = gts + (1.0 - fg_sorted).cumsum(0)
    jaccard = 1.0 - intersection / union
    grad = torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]], 0)  # the Lovasz extension's gradient
    return (errors_sorted * grad).sum(0).mean()
