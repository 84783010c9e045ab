"""The frozen tokenizer's tokens of every training frame, computed once and kept (stage 2).

OccWorld trains the world model with its tokenizer frozen (``freeze_dict`` vae=True), so a frame's
quantization is the same at every step: re-quantizing each window is ~15 % of a world-model step of the
synthetic-v1 recipe (docs/performance.md, "Training near its floor"), all of it work done before.
A :class:`TokenCache` quantizes each frame the first time a window holds it and serves every later window
from memory.

Each frame is quantized alone, so its tokens do not depend on which window first held it: a resumed run
reads the very tokens the uninterrupted one did, bit for bit. They equal a whole window's pass up to
float rounding (the convolutions block a batch of 11 frames differently from one: ~1e-6 on the features,
the same ids).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..tokenizers.base import QuantizedScale, Tokenizer
from .errors import TrainingError

__all__ = ["TokenCache"]

GiB = 2**30


def frame_bytes(tokenizer: Tokenizer) -> int:
    """Bytes one frame takes in the cache: per scale its int64 ids and its fp32 codes and features."""
    return sum(scale.grid[0] * scale.grid[1] * (8 + 2 * 4 * scale.code_dim) for scale in tokenizer.scales)


class TokenCache:
    """The frozen `tokenizer`'s :meth:`~Tokenizer.quantize` of each frame of a run's `frames` frames, on the
    device of the occupancy it is given; refused when they need more than `budget_gib`."""

    def __init__(self, tokenizer: Tokenizer, frames: int, budget_gib: float) -> None:
        need = frames * frame_bytes(tokenizer) / GiB
        if need > budget_gib:
            raise TrainingError(
                f"token_cache_gib={budget_gib:g} is too small for the {frames} frames of the training data: their "
                f"tokens take {need:.2f} GiB. Raise it to at least {need:.2f} if the memory is there, or set it "
                "to 0 to quantize every window at every step."
            )
        self.tokenizer = tokenizer
        self._frames: dict[tuple[str, int], list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]] = {}

    def __len__(self) -> int:
        return len(self._frames)

    @torch.no_grad()
    def quantize(self, occ: torch.Tensor, scenes: Sequence[str], starts: torch.Tensor) -> list[QuantizedScale]:
        """``tokenizer.quantize(occ)`` for a batch of windows: occ (B, T, X, Y, Z) holds the frames
        ``starts[b] .. starts[b] + T - 1`` of scene ``scenes[b]`` (a training batch's ``scene`` and
        ``start``). Frames not yet cached are quantized, one at a time, and kept. The VQ loss and codebook
        statistics of a frozen tokenizer are not kept: the result has loss 0 and no stats."""
        windows = []
        for b, (scene, start) in enumerate(zip(scenes, starts.tolist(), strict=True)):
            window = []
            for t in range(occ.shape[1]):
                key = (scene, start + t)
                if key not in self._frames:
                    scales = self.tokenizer.quantize(occ[b : b + 1, t : t + 1])
                    self._frames[key] = [(q.indices[0, 0], q.codes[0, 0], q.features[0, 0]) for q in scales]
                window.append(self._frames[key])
            windows.append(window)
        zero = occ.new_zeros((), dtype=torch.float32)

        def stacked(k: int, part: int) -> torch.Tensor:  # (B, T, ...) of scale k's ids, codes or features
            return _stack([[frame[k][part] for frame in window] for window in windows])

        return [
            QuantizedScale(stacked(k, 0), stacked(k, 1), stacked(k, 2), zero, {})
            for k in range(len(self.tokenizer.scales))
        ]


def _stack(windows: list[list[torch.Tensor]]) -> torch.Tensor:
    """(B, T, ...) of each window's per-frame ids (h, w) or vectors (D, h, w), the vectors laid out as a
    window's own pass gives them, channels last: a frame quantized alone comes out contiguous at some
    scales (the convolutions' choice for a batch of one), and the forecaster is 20 % slower on that."""
    if windows[0][0].dim() == 2:
        return torch.stack([torch.stack(window) for window in windows])
    last = torch.stack([torch.stack([frame.permute(1, 2, 0) for frame in window]) for window in windows])
    return last.permute(0, 1, 4, 2, 3)  # (B, T, h, w, D) -> (B, T, D, h, w), D at stride 1
