"""The training data of a recipe: windows of its scenes, an epoch sampler shared out over the
processes, and a DataLoader whose randomness resumes exactly."""

from __future__ import annotations

import torch
from torch.utils.data import DataLoader

from ..data import OccupancyWindows, SceneIndexError, collate_windows
from ..errors import InputError
from .config import TrainConfig
from .distributed import DistributedContext, EpochSampler
from .errors import TrainingError

__all__ = ["make_loader"]


def make_loader(
    cfg: TrainConfig, ctx: DistributedContext, fields: tuple[str, ...] = ()
) -> tuple[OccupancyWindows, EpochSampler, DataLoader]:
    """The windows of ``cfg.data`` with the per-voxel `fields` the model learns (``("flow",)`` for a flow
    head), the sampler of this process's share of each epoch, and their loader."""
    try:
        windows = OccupancyWindows(
            cfg.data.root,
            cfg.data.window,
            draws_per_scene=cfg.data.draws_per_scene,
            seed=cfg.seed,
            cache=cfg.data.cache,
            fields=fields,
        )
    except (SceneIndexError, InputError) as error:
        raise TrainingError(f"data.root={cfg.data.root!r}: {error}") from error
    sampler = EpochSampler(len(windows), cfg.batch_size, seed=cfg.seed, rank=ctx.rank, world_size=ctx.world_size)
    loader = DataLoader(
        windows,
        batch_size=cfg.batch_size,
        sampler=sampler,
        num_workers=cfg.data.workers,
        collate_fn=collate_windows,
        # Its own generator: a DataLoader otherwise draws a worker seed from the global RNG at every
        # epoch start, and a run resumed mid-epoch would then drift from an uninterrupted one.
        generator=torch.Generator().manual_seed(cfg.seed),
    )
    return windows, sampler, loader
