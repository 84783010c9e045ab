"""torchrun / DistributedDataParallel plumbing, and a resumable, deterministic sampler."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch.utils.data import Sampler

from ..errors import InputError

__all__ = ["DistributedContext", "EpochSampler", "setup_distributed"]


@dataclass(frozen=True)
class DistributedContext:
    """This process's place in a ``torch.distributed`` run (rank 0 of 1 when it runs alone)."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def main(self) -> bool:
        return self.rank == 0


def setup_distributed(device: str | None = None) -> DistributedContext:
    """Join the process group that torchrun describes (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``) or run
    alone. NCCL on CUDA, gloo on CPU."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank, local = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    cuda = torch.cuda.is_available() if device is None else device.startswith("cuda")
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo")
    if cuda:
        torch.cuda.set_device(local)
        target = torch.device("cuda", local)
    else:
        target = torch.device("cpu")
    return DistributedContext(rank, world, local, target)


class EpochSampler(Sampler[int]):
    """Indices of one process, one epoch: a permutation seeded by (seed, epoch), cut into global batches
    of ``batch_size * world_size`` (the last incomplete one dropped), each split between the processes.

    So a run on N processes sees exactly the batches that one process with an N times larger batch sees,
    and :meth:`state` / ``start`` resume in the middle of an epoch.
    """

    def __init__(self, length: int, batch_size: int, *, seed: int = 0, rank: int = 0, world_size: int = 1) -> None:
        self.length, self.batch_size, self.seed, self.rank, self.world_size = length, batch_size, seed, rank, world_size
        self.epoch, self.start = 0, 0
        if self.batches_per_epoch == 0:
            raise InputError(
                f"{length} samples make no global batch of {batch_size * world_size} "
                f"({batch_size} per process x {world_size} processes): lower batch_size or add data."
            )

    @property
    def batches_per_epoch(self) -> int:
        return self.length // (self.batch_size * self.world_size)

    def set_epoch(self, epoch: int, start_batch: int = 0) -> None:
        self.epoch, self.start = epoch, start_batch

    def __len__(self) -> int:
        return (self.batches_per_epoch - self.start) * self.batch_size

    def __iter__(self) -> Iterator[int]:
        order = torch.randperm(self.length, generator=torch.Generator().manual_seed(self.seed * 100_003 + self.epoch))
        step = self.batch_size * self.world_size
        for b in range(self.start, self.batches_per_epoch):
            chunk = order[b * step + self.rank * self.batch_size : b * step + (self.rank + 1) * self.batch_size]
            yield from chunk.tolist()
