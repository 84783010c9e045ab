"""Writing files and folders atomically: whole or not at all, with the permissions a plain write gives.

A crash mid-write leaves the previous version in place (or nothing), never half a file. The temporary
file or folder lives next to its target, so the final rename stays on one file system. A write the
system refuses (a full disk, a size limit, a read-only place) is raised as an OSError that names the
final file, and :func:`storage_advice` says in one line what to do about it.
"""

from __future__ import annotations

import errno
import glob
import hashlib
import json
import os
import re
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import save_file

from .errors import InputError, PathTakenError, StorageError

__all__ = [
    "atomic_folder",
    "atomic_write",
    "check_output",
    "save_safetensors",
    "sha256_file",
    "storage_advice",
    "sweep_stale",
    "temporary_name",
]

# What to do when the operating system refuses a file operation, by errno: (a write, for sure?, advice).
_STORAGE_ADVICE = {
    errno.ENOSPC: (True, "the disk is full: free some space or write somewhere else"),
    errno.EDQUOT: (True, "the disk quota is used up: free some space or write somewhere else"),
    errno.EFBIG: (True, "a file-size limit stops the write (ulimit -f): raise it or write somewhere else"),
    errno.EROFS: (True, "the file system is read-only: write somewhere else"),
    errno.EACCES: (False, "fix its permissions or use another place"),
    errno.ENOTDIR: (False, "a part of the path is a file, not a folder: use another place"),
    errno.ENAMETOOLONG: (False, "a name in the path is too long for the file system: use a shorter one"),
    errno.EPERM: (False, "fix its permissions or use another place"),
}


_NUMBERS = re.compile(r"\[\s*(-?[\d.eE+-]+(?:,\s*-?[\d.eE+-]+)*)\s*\]")


def json_text(data: object) -> str:
    """Indented JSON with each innermost list of numbers on one line: an evaluation's per-scene counts
    stay readable and a tenth of their size."""
    return _NUMBERS.sub(lambda m: "[" + ", ".join(m[1].replace(",", " ").split()) + "]", json.dumps(data, indent=2))


def storage_advice(error: OSError) -> str | None:
    """One line for an OSError a user can fix (a full disk, a size limit, a read-only or forbidden
    place), naming the file; None for any other."""
    if error.errno not in _STORAGE_ADVICE:
        return None
    write, advice = _STORAGE_ADVICE[error.errno]
    where = error.filename or "a file"
    problem = error.strerror or os.strerror(error.errno)
    return f"{'cannot write ' if write else ''}{where}: {problem}; {advice}."


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """The sha256 hex digest of a file, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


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
        raise StorageError(number, os.strerror(number), str(path)) from error


def _raise_naming(error: BaseException, target: Path, tmp: Path | None = None) -> None:
    """Re-raise a failed write's OSError naming what was being written: `target`, or its file for an
    error in the temporary folder `tmp` (whose random name means nothing to a reader)."""
    if not isinstance(error, OSError) or error.errno is None:
        return
    name = error.filename
    if name is None:
        raise StorageError(error.errno, error.strerror, str(target)) from error
    if tmp is not None and Path(name).is_relative_to(tmp):
        raise StorageError(error.errno, error.strerror, str(target / Path(name).relative_to(tmp))) from error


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


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def temporary_name(prefix: str) -> str:
    """``<prefix><pid>-<random>``: a temporary file or folder name that :func:`sweep_stale` can tell is
    left over (its process is gone)."""
    return f"{prefix}{os.getpid()}-{uuid.uuid4().hex[:8]}"


def sweep_stale(parent: Path, prefix: str) -> list[Path]:
    """Remove what a killed process left under `parent`: the entries named by :func:`temporary_name` with
    `prefix` whose process no longer runs. Returns what it removed."""
    removed = []
    for path in Path(parent).glob(f"{glob.escape(prefix)}*"):
        pid = path.name[len(prefix) :].split("-", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def check_output(out: Path, sources: Iterable[Path] = (), *, overwrite: bool = False, what: str = "dataset") -> Path:
    """`out` if a command may write a `what` there: never its own source (the same folder, one inside it,
    or one that holds it), and a folder with content only with `overwrite`. Raises ``FileExistsError``
    or ``ValueError`` naming the folder and the fix."""
    out = Path(out)
    target = out.resolve()
    for source in sources:
        held = Path(source).resolve()
        inside = held.is_dir() and target.is_relative_to(held)  # a file's siblings are not read: no clash
        if target == held or inside or held.is_relative_to(target):
            relation = "is" if target == held else "lies inside" if inside else "holds"
            raise InputError(
                f"{out} {relation} the source {source}: writing the {what} there would overwrite what it reads. "
                "Write it into another folder."
            )
    if out.exists() and not out.is_dir():
        raise PathTakenError(f"{out} is a file, not a folder: write the {what} somewhere else.")
    existing = next((p for p in out.parents if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise PathTakenError(f"{existing}, a part of {out}, is a file, not a folder: write the {what} somewhere else.")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise PathTakenError(
            f"{out} is not empty: pass --overwrite (overwrite=True) to replace it whole, or write into another folder."
        )
    return out


@contextmanager
def atomic_folder(folder: Path) -> Iterator[Path]:
    """Yield a temporary folder to fill; on success it replaces `folder` (fsynced, permissions as a
    plain ``mkdir`` would give), on any error it is removed and `folder` is left as it was. A killed
    process leaves its temporary sibling behind, which the next write beside it sweeps away."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    prefix = f".{folder.name}.tmp-"
    sweep_stale(folder.parent, prefix)
    tmp = folder.parent / temporary_name(prefix)
    tmp.mkdir()
    try:
        yield tmp
        mask = _umask()
        for path in tmp.rglob("*"):
            if path.is_file():
                _fsync(path)
                path.chmod(0o666 & ~mask)
        tmp.chmod(0o777 & ~mask)
        if folder.exists():  # killed between the renames: `.<name>.old` is the previous copy, whole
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
