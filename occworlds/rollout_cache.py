"""The rollout cache: what the temporal layers of a forecaster keep of the frames fed so far, so that
an autoregressive rollout computes each frame once (:class:`~occworlds.forecasters.Forecaster`)."""

from __future__ import annotations

import torch

from .errors import InputError

__all__ = ["CacheSlot", "RolloutCache"]


class RolloutCache:
    """What the temporal layers of one forecaster keep of the frames fed so far (``frames`` of them):
    one :class:`CacheSlot` per layer, owned by that layer's mixer (see :meth:`TemporalMixer.step`).

    Growing by default: each pass appends its frames, so every step of a rollout sees longer tensors.
    With ``max_frames`` it is static, as gpt-fast's and Hugging Face's static caches are: each tensor is
    allocated at its full length on its first write and then written in place, attention reads the
    whole buffer under the causal mask (frames not yet written lie after every query), and the
    position of a pass's frames is a tensor. Every step of a rollout then has the same shapes, so
    ``torch.compile`` compiles the step once and CUDA graphs can replay it.
    """

    def __init__(self, max_frames: int | None = None, device: torch.device | str | None = None) -> None:
        self.frames = 0
        self.max_frames = max_frames
        self.device = device
        self._slots: dict[int, CacheSlot] = {}
        self.position: int | torch.Tensor = self._position()

    @property
    def static(self) -> bool:
        return self.max_frames is not None

    def slot(self, layer: torch.nn.Module) -> CacheSlot:
        return self._slots.setdefault(id(layer), CacheSlot(self))

    def positions(self, frames: int) -> torch.Tensor:
        """(frames,) the absolute positions of the `frames` frames that this pass feeds."""
        return torch.arange(frames, device=self.device) + self.position

    def advance(self, frames: int) -> None:
        """Count the `frames` frames of a finished pass (:meth:`Forecaster.__call__` does)."""
        self.frames += frames
        if self.static and self.frames > self.max_frames:
            raise InputError(
                f"A static RolloutCache of max_frames = {self.max_frames} was fed {self.frames} frames: "
                "allocate it for every input frame of the rollout (history plus steps minus one)."
            )
        self.position = self._position()

    def _position(self) -> int | torch.Tensor:
        # A fresh tensor rather than one added to in place: a compiled step reads it as an input.
        return torch.tensor(self.frames, device=self.device) if self.static else self.frames

    @property
    def nbytes(self) -> int:
        """The memory the cached tensors take."""
        return sum(t.nbytes for slot in self._slots.values() for t in slot.values())


class CacheSlot(dict):
    """One layer's tensors in a :class:`RolloutCache`, by name; ``extend`` appends frames to one of them."""

    def __init__(self, cache: RolloutCache) -> None:
        super().__init__()
        self.cache = cache

    @property
    def position(self) -> int | torch.Tensor:
        """The absolute position of the first frame of this pass (an int, a 0-d tensor when static)."""
        return self.cache.position

    def positions(self, frames: int) -> torch.Tensor:
        """(frames,) the absolute positions of this pass's `frames` frames."""
        return self.cache.positions(frames)

    def extend(self, key: str, new: torch.Tensor, dim: int) -> torch.Tensor:
        """Append `new`'s frames along `dim` (the time axis) to ``self[key]`` and return all of them: in
        a static cache the whole buffer of ``max_frames``, whose frames not yet written are zero."""
        if not self.cache.static:
            self[key] = new if key not in self else torch.cat([self[key], new], dim=dim)
            return self[key]
        if key not in self:
            shape = list(new.shape)
            shape[dim] = self.cache.max_frames
            self[key] = new.new_zeros(shape)
        return self[key].index_copy_(dim, self.cache.positions(new.shape[dim]), new)
