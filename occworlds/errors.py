"""The one family of errors occworlds raises: ``except occworlds.OccworldsError`` catches them all.

Each error also derives from the built-in exception of its nature (a ``ValueError`` for a wrong value,
a ``FileNotFoundError`` for a missing file, ...), so ``except ValueError`` keeps working. Where a file
is concerned, ``error.path`` names it. Anything else that escapes the library is a bug: the CLI prints
this family as one line and lets every other exception keep its traceback.

The families' own errors live beside their concept (``ConfigError`` in ``config``, ``CheckpointError``
in ``hub.format``, ``SceneIndexError`` in ``data.index``, ...) and subclass one of these.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

__all__ = [
    "FrozenConfigError",
    "IncompleteComponentError",
    "InputError",
    "MissingExtraError",
    "MissingFileError",
    "OccworldsError",
    "PathTakenError",
    "StorageError",
    "WrongTypeError",
]


class OccworldsError(Exception):
    """The base of every error the library raises on purpose; ``path``: the file concerned, if any."""

    def __init__(self, message: str, *, path: str | Path | None = None) -> None:
        super().__init__(message)
        self.path = None if path is None else Path(path)


class InputError(OccworldsError, ValueError):
    """A value that breaks a documented expectation: a shape, a dtype, an id out of range, a NaN pose, an option."""


class WrongTypeError(OccworldsError, TypeError):
    """An argument of the wrong type (a config object of another component, a module that cannot be saved)."""


class MissingFileError(OccworldsError, FileNotFoundError):
    """A file or folder that was named but does not exist."""


class PathTakenError(OccworldsError, FileExistsError):
    """A path that cannot be written as asked: a file where a folder should go, a dataset that exists."""


class StorageError(OccworldsError, OSError):
    """A write the file system refused (full, read-only, forbidden), naming the file; ``errno``,
    ``strerror`` and ``filename`` as an ``OSError``'s."""

    def __init__(self, errno: int, strerror: str, filename: str | Path) -> None:
        OSError.__init__(self, errno, strerror, str(filename))
        self.path = Path(filename)


class MissingExtraError(OccworldsError, ImportError):
    """An optional dependency a family needs (``pip install "occworlds[llm]"``)."""


class IncompleteComponentError(OccworldsError, NotImplementedError):
    """A component subclass that does not implement a method of its protocol."""


class FrozenConfigError(OccworldsError, dataclasses.FrozenInstanceError):
    """An attempt to change a built config in place (``cfg.replace(...)`` gives a changed copy)."""
