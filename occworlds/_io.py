"""Writing files and folders atomically: whole or not at all, with the permissions a plain write gives.

A crash mid-write leaves the previous version in place (or nothing), never half a file. The temporary
file or folder lives next to its target, so the final rename stays on one file system. A write the
system refuses (a full disk, a size limit, a read-only place) is raised as an OSError that names the
final file, and :func:`storage_advice` says in one line what to do about it.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import save_file

__all__ = ["atomic_folder", "atomic_write", "save_safetensors", "storage_advice"]

# What to do when the operating system refuses a file operation, by errno: (a write, for sure?, advice).
_STORAGE_ADVICE = {
    errno.ENOSPC: (True, "the disk is full: free some space or write somewhere else"),
    errno.EDQUOT: (True, "the disk quota is used up: free some space or write somewhere else"),
    errno.EFBIG: (True, "a file-size limit stops the write (ulimit -f): raise it or write somewhere else"),
    errno.EROFS: (True, "the file system is read-only: write somewhere else"),
    errno.EACCES: (False, "fix its permissions or use another place"),
    errno.EPERM: (False, "fix its permissions or use another place"),
}


def storage_advice(error: OSError) -> str | None:
    """One line for an OSError a user can fix (a full disk, a size limit, a read-only or forbidden
    place), naming the file; None for any other."""
    if error.errno not in _STORAGE_ADVICE:
        return None
    write, advice = _STORAGE_ADVICE[error.errno]
    where = error.filename or "a file"
    problem = error.strerror or os.strerror(error.errno)
    return f"{'cannot write ' if write else ''}{where}: {problem}; {advice}."


def save_safetensors(tensors: Mapping[str, torch.Tensor], path: Path, metadata: dict[str, str] | None = None) -> None:
    """``safetensors.torch.save_file``, with its I/O failures raised as the OSError they are (errno and
    file name), not as a SafetensorError that names neither."""
    try:
        save_file(dict(tensors), str(path), metadata=metadata)
    except SafetensorError as error:
        code = re.search(r"os error (\d+)", str(error))  # "I/O error: File too large (os error 27)"
        if code is None:
            raise
        number = int(code.group(1))
        raise OSError(number, os.strerror(number), str(path)) from error


def _raise_naming(error: BaseException, target: Path, tmp: Path | None = None) -> None:
    """Re-raise a failed write's OSError naming what was being written: `target`, or its file for an
    error in the temporary folder `tmp` (whose random name means nothing to a reader)."""
    if not isinstance(error, OSError) or error.errno is None:
        return
    name = error.filename
    if name is None:
        raise OSError(error.errno, error.strerror, str(target)) from error
    if tmp is not None and Path(name).is_relative_to(tmp):
        raise OSError(error.errno, error.strerror, str(target / Path(name).relative_to(tmp))) from error


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def atomic_write(path: Path, write: Callable[[Path], object], suffix: str = "") -> None:
    """Write through `write(tmp_path)` to a temporary file in the same folder, fsync, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        _fsync(tmp)
        tmp.chmod(0o666 & ~_umask())  # mkstemp makes files private (0600)
        os.replace(tmp, path)
    except BaseException as error:
        tmp.unlink(missing_ok=True)
        _raise_naming(error, path)
        raise


@contextmanager
def atomic_folder(folder: Path) -> Iterator[Path]:
    """Yield a temporary folder to fill; on success it replaces `folder` (fsynced, permissions as a
    plain ``mkdir`` would give), on any error it is removed and `folder` is left as it was."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}."))
    try:
        yield tmp
        mask = _umask()
        for path in tmp.rglob("*"):
            if path.is_file():
                _fsync(path)
                path.chmod(0o666 & ~mask)
        tmp.chmod(0o777 & ~mask)  # mkdtemp makes folders private (0700)
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            folder.rename(old)
            tmp.rename(folder)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(folder)
    except BaseException as error:
        shutil.rmtree(tmp, ignore_errors=True)
        _raise_naming(error, folder, tmp)
        raise
