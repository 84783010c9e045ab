"""The error of a training that cannot start or go on."""

from __future__ import annotations

from ..errors import OccworldsError

__all__ = ["TrainingError"]


class TrainingError(OccworldsError, RuntimeError):
    """A run that cannot start or go on, with what to do about it."""
