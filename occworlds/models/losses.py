"""Stage-2 losses (OccWorld ``config/train_occworld.py``): code cross-entropy and the planning loss."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange

__all__ = ["plan_regression_loss", "plan_step_loss", "token_cross_entropy"]


def token_cross_entropy(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy of code logits ``(B, T, V, h, w)`` against ids ``(B, T, h, w)``, or against soft
    targets ``(B, T, h, w, V)`` (a distribution over the V codes per token) minus the targets' entropy.

    For soft targets that is KL(targets || prediction): the gradient of the cross-entropy, but a value
    that reaches 0 when the prediction matches, as the cross-entropy with hard ids does. The targets'
    entropy is a constant, computed without gradient as p log p (``F.kl_div``'s ``xlogy`` took 1.7x
    as long forward and backward on the recipe's shapes, docs/performance.md).
    """
    flat = rearrange(logits.float(), "b t v h w -> (b t h w) v")
    if targets.dim() == logits.dim():  # soft targets
        p = rearrange(targets.float(), "b t h w v -> (b t h w) v")
        with torch.no_grad():
            entropy = -(p * p.clamp_min(torch.finfo(p.dtype).tiny).log()).sum() / p.shape[0]  # 0 log 0 = 0
        return F.cross_entropy(flat, p) - entropy
    return F.cross_entropy(flat, targets.reshape(-1))


def plan_regression_loss(
    poses: torch.Tensor, target: torch.Tensor, commands: torch.Tensor, metres_per_radian: float = 20.0
) -> torch.Tensor:
    """OccWorld's ``PlanRegLossLidar`` (l2, all frames): trajectories are cumulative sums of the per-frame
    motions, and the distance of every mode's trajectory to the ground truth counts only where that
    mode is the ground-truth command; the sum is divided by B and T.

    poses ``(B, T, M, P)`` predicted motion per mode, target ``(B, T, P)``, commands one-hot ``(B, T, M)``.
    With turns (P = 3, :mod:`occworlds.ego`; ours) each mode's summed turn error is added too, as the
    metres it moves a point `metres_per_radian` away: the error it makes in a motion-compensated grid.
    """
    B, T = target.shape[:2]
    poses, target = poses.float().cumsum(1), target.float().cumsum(1)[:, :, None]
    error = torch.linalg.vector_norm(poses[..., :2] - target[..., :2], dim=-1)  # (B, T, M)
    if target.shape[-1] == 3:
        error = error + metres_per_radian * (poses[..., 2] - target[..., 2]).abs()
    return (error * commands.float()).sum() / (B * T)


def plan_step_loss(
    poses: torch.Tensor, target: torch.Tensor, commands: torch.Tensor, metres_per_radian: float = 20.0
) -> torch.Tensor:
    """Ours: the L1 error of every step on its own, (x, y) in metres plus a turn error counted at
    `metres_per_radian`, of the mode of each step's command, averaged over B and T.

    Shapes as :func:`plan_regression_loss`. Unlike OccWorld's loss it does not sum the steps first, so
    the error of one step is not charged again to every later one: each position learns its own step.
    """
    error = (poses.float() - target.float()[:, :, None]).abs()  # (B, T, M, P)
    per_mode = error[..., :2].sum(-1)
    if target.shape[-1] == 3:
        per_mode = per_mode + metres_per_radian * error[..., 2]
    return (per_mode * commands.float()).sum(-1).mean()
