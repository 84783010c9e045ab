"""OccWorld's optimisation (config/train_*.py): AdamW, gradient clipping, a cosine schedule stepped per
optimizer step after a linear warm-up (timm's CosineLRScheduler), and fp16's gradient scaler."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from timm.scheduler import CosineLRScheduler

from .config import TrainConfig

__all__ = ["Optimization", "make_optimization"]


@dataclass
class Optimization:
    """The optimizer, its schedule over `schedule_steps` and the fp16 scaler (None otherwise)."""

    optimizer: torch.optim.Optimizer
    scheduler: CosineLRScheduler
    scaler: torch.amp.GradScaler | None
    grad_clip: float  # max gradient norm; 0: none
    schedule_steps: int

    def backward(self, loss: torch.Tensor) -> None:
        (self.scaler.scale(loss) if self.scaler is not None else loss).backward()

    def step(self, step: int) -> float:
        """One optimizer step on the accumulated gradients, taken as step `step`; the gradient norm."""
        if self.scaler is not None:
            self.scaler.unscale_(self.optimizer)
        params = [p for group in self.optimizer.param_groups for p in group["params"]]
        clip = self.grad_clip if self.grad_clip > 0 else float("inf")
        grad_norm = float(torch.nn.utils.clip_grad_norm_(params, clip))
        if self.scaler is not None:
            self.scaler.step(self.optimizer)
            self.scaler.update()
        else:
            self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        # OccWorld's train.py order: step_update(global_iter), then global_iter += 1, so step k runs
        # at lr(k - 1) (step 0 at the warm-up's start).
        self.scheduler.step_update(step)
        return grad_norm

    @property
    def lr(self) -> float:
        return self.optimizer.param_groups[0]["lr"]


def make_optimization(module: torch.nn.Module, cfg: TrainConfig, run_steps: int) -> Optimization:
    """AdamW over `module`'s trainable parameters, its schedule spanning ``optim.schedule_steps`` or the
    run's `run_steps` (every step of its epochs)."""
    opt = cfg.optim
    params = [p for p in module.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(
        params, lr=opt.lr, betas=opt.betas, weight_decay=opt.weight_decay, fused=opt.fused or None
    )
    steps = opt.schedule_steps or run_steps
    scheduler = CosineLRScheduler(
        optimizer,
        t_initial=steps,
        lr_min=opt.min_lr,
        warmup_t=opt.warmup_steps,
        warmup_lr_init=opt.warmup_lr,
        t_in_epochs=False,
    )
    scaler = torch.amp.GradScaler("cuda") if cfg.precision == "fp16" else None
    return Optimization(optimizer, scheduler, scaler, opt.grad_clip, steps)
