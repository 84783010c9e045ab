"""A whole world model: it builds, trains a few steps and forecasts."""

from __future__ import annotations

import tempfile
from typing import Any

import torch

from ..ego import ego_steps
from .checks import Spec, _check, _require

__all__ = ["check_model"]


# ---- a whole world model -------------------------------------------------------------------------
def check_model(spec: Spec, *, grid: tuple[int, int, int] = (32, 32, 4), steps: int = 8, **overrides: Any) -> None:
    """Build a world model (a preset or config, with `overrides`) on a small `grid`, fit its forecaster
    to two windows of a synthetic scene for `steps` AdamW steps (the loss must fall by 30 %) and
    forecast 3 frames from 3."""
    from ..data import OccupancyWindows, SynthConfig, collate_windows, synthesize
    from ..models import build_model

    name = spec if isinstance(spec, str) else spec.get("type", "model")
    component = f"model {name!r}"
    with _check(component, "build"):
        model = build_model(
            spec, **{**overrides, "tokenizer": {**overrides.get("tokenizer", {}), "grid_size": list(grid)}}
        )
    with tempfile.TemporaryDirectory() as tmp:
        index = synthesize(tmp, 1, config=SynthConfig(grid_size=grid, frames=8), progress=False)
        batch = collate_windows([OccupancyWindows(index, 6, mode="sequential")[i] for i in range(2)])
    # The occupancy as the data gives it (uint8), as `occworlds forecast` and the evaluation pass it on.
    occ, poses, commands = batch["occ"], ego_steps(batch, model.pose_dims), batch["commands"]
    with _check(component, "training"):
        torch.manual_seed(0)
        optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=2e-3)
        losses = []
        for _ in range(steps):
            torch.manual_seed(0)  # the same draw every step: a denoising loss then measures the fit, not its noise
            loss = model(occ, poses, commands).loss
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        _require(losses[-1] < 0.7 * losses[0], f"the loss went {losses[0]:.3f} -> {losses[-1]:.3f} in {steps} steps")
    with _check(component, "forecast"), torch.no_grad():
        out = model.eval().forecast(occ[:, :3], poses[:, :3], commands, steps=3)
        _require(tuple(out.occupancy.shape) == (2, 3, *grid), f"occupancy {tuple(out.occupancy.shape)}")
        _require(tuple(out.trajectory.shape) == (2, 3, 2), f"trajectory {tuple(out.trajectory.shape)}")
