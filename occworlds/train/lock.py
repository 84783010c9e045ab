"""One writer per run folder: two trainings in one folder would overwrite each other's checkpoints.

An exclusive ``flock`` on ``<run>/.lock``, held while the :class:`~occworlds.train.Trainer` lives. The
kernel drops it when the process ends, however it ends, so a killed run never leaves a stale lock;
the file records who holds it, for the error the next writer gets.
"""

from __future__ import annotations

import fcntl
import os
import socket
from pathlib import Path

__all__ = ["RunLock", "RunLockedError"]


class RunLockedError(RuntimeError):
    """Another process is training into the same run folder."""


class RunLock:
    """Hold ``folder/.lock`` exclusively, or raise :class:`RunLockedError` naming its holder."""

    def __init__(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.path = folder / ".lock"
        self._file = open(self.path, "a+")  # noqa: SIM115 (held open for the run's life)
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.seek(0)
            holder = self._file.read().strip() or "another process"
            self._file.close()
            raise RunLockedError(
                f"{folder} is being trained by {holder}: one training per run folder. Wait for it to finish, "
                "or train into another folder (--out)."
            ) from None
        self._file.seek(0)
        self._file.truncate()
        self._file.write(f"PID {os.getpid()} on {socket.gethostname()}\n")
        self._file.flush()

    def release(self) -> None:
        if not self._file.closed:
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
