"""A run folder and its one writer: the lock, the checkpoints, the metrics log.

``<out>/`` holds ``checkpoints/step-N/`` (:mod:`.checkpoint`), ``metrics.jsonl`` (one record per logged
step and validation, :mod:`.logs`), ``tensorboard/`` or ``mlruns/`` for the trackers a recipe asks for,
and ``final/`` (the exported model). Two trainings in one folder would overwrite each other's
checkpoints, so the folder is locked (``filelock`` on ``<out>/.lock``, which the system drops however
the process ends) while a :class:`~occworlds.train.Trainer` lives; ``<out>/.lock.holder`` names the
holder for the next writer's error.
"""

from __future__ import annotations

import json
import logging
import os
import socket
from pathlib import Path
from typing import Any

import filelock
import torch

from .._io import atomic_write
from ..errors import OccworldsError
from .checkpoint import latest_checkpoint, load_checkpoint, recover, save_checkpoint
from .logs import Record, Tracker, open_trackers

__all__ = ["RunFolder", "RunLockedError"]

logger = logging.getLogger(__name__)


class RunLockedError(OccworldsError, RuntimeError):
    """Another process (or another trainer of this one) is training into the same run folder."""


def _logged_step(line: str) -> int | None:
    """The step of a metrics.jsonl line; None for a line torn by a kill mid-write."""
    try:
        return int(json.loads(line).get("step", 0))
    except (json.JSONDecodeError, AttributeError, TypeError, ValueError):
        return None


class RunFolder:
    """The folder a run writes, held by one writer from construction to :meth:`release`.

    Only the main process of a distributed run writes (`main`); the others read checkpoints alone.
    Construction removes what an interrupted save left in ``checkpoints/``.
    """

    def __init__(self, out: Path, *, main: bool = True) -> None:
        self.out, self.main = Path(out), main
        self.checkpoints = self.out / "checkpoints"
        self.metrics = self.out / "metrics.jsonl"
        self._lock: filelock.BaseFileLock | None = None
        self.trackers: list[Tracker] = []
        if not main:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock = filelock.FileLock(self.out / ".lock")
        holder = self.out / ".lock.holder"
        try:
            self._lock.acquire(timeout=0)
        except filelock.Timeout:
            who = holder.read_text().strip() if holder.is_file() else "another process"
            raise RunLockedError(
                f"{self.out} is being trained by {who}: one training per run folder. Wait for it to finish, "
                "or train into another folder (--out).",
                path=self.out,
            ) from None
        holder.write_text(f"PID {os.getpid()} on {socket.gethostname()}\n")
        if self.checkpoints.is_dir():
            for leftover in recover(self.checkpoints):
                logger.info("removed %s, left by an interrupted save", leftover)

    def release(self) -> None:
        """Close the trackers and free the folder for another writer."""
        for tracker in self.trackers:
            tracker.close()
        self.trackers = []
        if self._lock is not None and self._lock.is_locked:
            self._lock.release()

    # ---- checkpoints
    def resume(
        self, module: torch.nn.Module, optimizer: torch.optim.Optimizer, ema: torch.nn.Module | None
    ) -> tuple[Path, dict[str, Any]] | None:
        """Load the newest complete checkpoint into the module, optimizer and EMA weights: it and its
        training state (step, epoch, position, scheduler...), or None when there is none."""
        checkpoint = latest_checkpoint(self.checkpoints)
        if checkpoint is None:
            return None
        return checkpoint, load_checkpoint(checkpoint, module, optimizer, ema)

    def save(
        self,
        step: int,
        module: torch.nn.Module,
        optimizer: torch.optim.Optimizer,
        state: dict[str, Any],
        *,
        ema: torch.nn.Module | None = None,
        keep: int = 3,
    ) -> Path | None:
        """Write the checkpoint of `step` atomically, keeping the newest `keep`: its folder, or None off the
        main process."""
        if not self.main:
            return None
        return save_checkpoint(self.checkpoints, step, module, optimizer, state, ema=ema, keep=keep)

    # ---- the metrics log
    def open_trackers(self, names: tuple[str, ...], params: dict[str, Any], mlflow_uri: str | None) -> None:
        """Send every record to the trackers `names` too (TensorBoard, MLflow; main process only)."""
        if self.main:
            self.trackers = open_trackers(names, self.out, params, mlflow_uri)

    def log(self, record: Record) -> None:
        """Append one record to metrics.jsonl and hand it to the trackers (main process only)."""
        if self.main:
            with open(self.metrics, "a") as f:
                f.write(record.to_json() + "\n")
            for tracker in self.trackers:
                tracker.log(record)

    def truncate_log(self, step: int) -> None:
        """Drop the log lines of steps after `step`: a resumed run redoes them, and each step appears once."""
        if not (self.main and self.metrics.is_file()):
            return
        lines = self.metrics.read_text().splitlines(keepends=True)
        kept = [line for line in lines if (logged := _logged_step(line)) is not None and logged <= step]
        if len(kept) != len(lines):
            atomic_write(self.metrics, lambda tmp: tmp.write_text("".join(kept)))
