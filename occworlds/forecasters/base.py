"""The forecaster protocol that every forecaster, plugins included, implements.

A forecaster reads a whole sequence of T frames at once (teacher forcing) and, at every position t,
predicts frame t+1: code logits per scale and the ego motion for each driving mode::

    out = forecaster(codes, rel_poses, commands, guide=guide)
    out.logits      # [(B, T, V_k, h_k, w_k)], coarse first: position t predicts frame t+1's tokens
    out.poses       # (B, T, M, 2): position t predicts rel_poses of frame t+1, one per mode
    out.scale_poses # [(B, T, M, 2)] per scale, for forecasters that plan at every scale; last = poses

``codes`` are the tokenizer's code vectors ``[(B, T, D_k, h_k, w_k)]`` (``tokenizer.embed(tokens)``),
``rel_poses (B, T, 2)`` and one-hot ``commands (B, T, 3)`` the ego history (see
:mod:`occworlds.contract`). Outputs at position t may depend on inputs at frames <= t only.

Multi-scale forecasters predict coarse to fine, and a finer scale needs the coarser scale's answer
for frame t+1. They obtain it by calling ``guide(k, logits_k)``, which returns the codes
``(B, T, D_k, h_k, w_k)`` of scale k for frames t+1: the world model's guide gives the ground-truth
codes under teacher forcing, or the embedding of the forecaster's own (sampled) prediction.

A forecaster with ``supports_cache = True`` also runs incrementally: given a :class:`RolloutCache`,
its inputs are only the frames after ``cache.frames`` and its outputs are those frames' positions,
equal to a full pass over all frames (causality makes the earlier positions unchanged). Rollout then
computes each frame once instead of once per step; forecasters without it are rerun in full.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch

from ..component import Component
from ..config import Config, ConfigError
from ..contract import check_ego
from ..tokenizers.base import TokenScale

__all__ = ["ForecastOutput", "Forecaster", "ForecasterConfig", "Guide", "RolloutCache"]

Guide = Callable[[int, torch.Tensor], torch.Tensor]


class RolloutCache:
    """What the temporal layers of one forecaster keep of the frames fed so far (``frames`` of them):
    one dict per layer, owned by that layer's mixer (see :meth:`TemporalMixer.step`)."""

    def __init__(self) -> None:
        self.frames = 0
        self._slots: dict[int, dict[str, torch.Tensor]] = {}

    def slot(self, layer: torch.nn.Module) -> dict[str, torch.Tensor]:
        return self._slots.setdefault(id(layer), {})


class ForecastOutput(NamedTuple):
    logits: list[torch.Tensor]  # [(B, T, V_k, h_k, w_k)], coarse first
    poses: torch.Tensor  # (B, T, M, 2) next-frame ego motion per driving mode
    scale_poses: list[torch.Tensor]  # [(B, T, M, 2)] the estimate of every scale, coarse first


@dataclass(kw_only=True)
class ForecasterConfig(Config):
    scales: tuple[TokenScale, ...]  # structural: the tokenizer's scales, coarse first
    mixer: str | dict = "plain"  # temporal mixer spec, used for every temporal attention
    num_modes: int = 3  # driving modes, one trajectory each (OccWorld / VAD: right, left, straight)
    max_frames: int = 15  # longest input sequence (OccWorld trains on 15 input frames)
    num_heads: int = 8

    nested_specs: ClassVar[dict[str, str]] = {"mixer": "mixer"}

    def __post_init__(self) -> None:
        if self.max_frames < 1:
            raise ConfigError(f"max_frames must be >= 1, got {self.max_frames}.")


class Forecaster(Component, abc.ABC):
    """Base class of forecasters; see the module docstring for the protocol."""

    Config = ForecasterConfig
    cfg: ForecasterConfig
    supports_cache: ClassVar[bool] = False  # forward(..., cache=RolloutCache()) runs incrementally

    @property
    def scales(self) -> tuple[TokenScale, ...]:
        return self.cfg.scales

    @abc.abstractmethod
    def forward(
        self,
        codes: list[torch.Tensor],
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        *,
        guide: Guide | None = None,
        cache: RolloutCache | None = None,
    ) -> ForecastOutput:
        """Teacher-forced pass over a whole sequence, or over the frames after ``cache.frames`` when
        a cache is given (``supports_cache``); see the module docstring."""

    def check_inputs(
        self, codes: list[torch.Tensor], rel_poses: torch.Tensor, commands: torch.Tensor, earlier: int = 0
    ) -> None:
        """Raise a ``ValueError`` naming the problem unless the inputs fit this forecaster (`earlier`
        frames already fed through a cache)."""
        if len(codes) != len(self.scales):
            raise ValueError(
                f"{type(self).__name__} forecasts {len(self.scales)} scale(s), got codes for {len(codes)}."
            )
        B, T = codes[0].shape[:2]
        for k, (c, scale) in enumerate(zip(codes, self.scales)):
            expected = (B, T, scale.code_dim, *scale.grid)
            if tuple(c.shape) != expected:
                raise ValueError(f"codes of scale {k} must be {expected} (B, T, D, h, w), got {tuple(c.shape)}.")
        if self.cfg.max_frames < earlier + T:
            raise ValueError(
                f"{earlier + T} input frames exceed max_frames = {self.cfg.max_frames} of this forecaster's "
                "temporal embeddings."
            )
        check_ego(rel_poses, commands, frames=T)
        if rel_poses.shape[0] != B:
            raise ValueError(f"rel_poses has batch {rel_poses.shape[0]}, codes have batch {B}.")
