"""The forecaster protocol that every forecaster, plugins included, implements.

A forecaster reads a whole sequence of T frames at once (teacher forcing) and, at every position t,
predicts frame t+1: code logits per scale and the ego motion for each driving mode::

    out = forecaster(codes, rel_poses, commands, guide=guide)
    out.logits      # [(B, T, V_k, h_k, w_k)], coarse first: position t predicts frame t+1's tokens
    out.poses       # (B, T, M, P): position t predicts rel_poses of frame t+1, one per mode
    out.scale_poses # [(B, T, M, P)] per scale, for forecasters that plan at every scale; last = poses

``codes`` are the tokenizer's code vectors ``[(B, T, D_k, h_k, w_k)]`` (``tokenizer.embed(tokens)``),
``rel_poses (B, T, 2)`` (``(B, T, 3)`` with the turn, for ``ego_yaw``; :mod:`occworlds.ego`) and
one-hot ``commands (B, T, 3)`` the ego history (see :mod:`occworlds.contract`). Outputs at position
t may depend on inputs at frames <= t only.

Multi-scale forecasters predict coarse to fine, and a finer scale needs the coarser scale's answer
for frame t+1. They obtain it by calling ``guide(k, logits_k)``, which returns the codes
``(B, T, D_k, h_k, w_k)`` of scale k for frames t+1: the world model's guide gives the ground-truth
codes under teacher forcing, or the embedding of the forecaster's own (sampled) prediction.

A forecaster with ``supports_cache = True`` also runs incrementally: given a :class:`RolloutCache`,
its inputs are only the frames after ``cache.frames`` and its outputs are those frames' positions,
equal to a full pass over all frames (causality makes the earlier positions unchanged). Rollout then
computes each frame once instead of once per step; forecasters without it are rerun in full. Its
forward reads where the new frames begin from ``cache.position`` (an int, or a 0-d tensor in a
static cache); the base class checks the inputs and counts the frames (``cache.advance``).

A forecaster with ``predicts_latents = True`` (:mod:`occworlds.forecasters.latent`) gives continuous
next-frame latents (``out.latents``) instead of logits and learns by its own ``denoising_loss``.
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
from ..ego import to_next_frame
from ..errors import InputError
from ..registry import register_base
from ..rollout_cache import CacheSlot, RolloutCache
from ..tokenizers.base import TokenScale

__all__ = ["CacheSlot", "ForecastOutput", "Forecaster", "ForecasterConfig", "Guide", "RolloutCache"]

Guide = Callable[[int, torch.Tensor], torch.Tensor]


class ForecastOutput(NamedTuple):
    """A forecaster's predictions of the next frame at every input frame: code logits per scale and ego motion."""

    logits: list[torch.Tensor]  # [(B, T, V_k, h_k, w_k)], coarse first
    poses: torch.Tensor  # (B, T, M, 2) next-frame ego motion per driving mode
    scale_poses: list[torch.Tensor]  # [(B, T, M, 2)] the estimate of every scale, coarse first
    # A latent forecaster's next-frame latents [(B, T, D_k, h_k, w_k)] in place of logits (which are then
    # empty): the world model reads them as code logits by their affinity to every code.
    latents: list[torch.Tensor] | None = None


@dataclass(kw_only=True)
class ForecasterConfig(Config):
    """Fields every forecaster has: its token scales (structural), its temporal mixer, heads and frame count."""

    scales: tuple[TokenScale, ...]  # structural: the tokenizer's scales, coarse first
    mixer: str | dict = "plain"  # temporal mixer spec, used for every temporal attention
    num_modes: int = 3  # driving modes, one trajectory each (OccWorld / VAD: right, left, straight)
    max_frames: int = 15  # longest input sequence (OccWorld trains on 15 input frames)
    num_heads: int = 8
    # Ours, off in OccWorld and CascadeOcc: the scene queries and tokens of every frame also receive its
    # pose token (the ego motion to the next frame and the command), as action-conditioned world
    # models do (DOME, Drive-OccWorld). Without it the scene branch must infer the ego motion from how
    # the tokens moved (docs/design-decisions.md, "World-model options of ours").
    ego_conditioning: bool = False
    # Ours, off in OccWorld and CascadeOcc: the scene queries of frame t (which predict frame t+1) read
    # frame t's codes moved into frame t+1's grid by the ego step rel_poses[t], so that "the same place
    # in the world" is the same position and the static scene only has to be copied
    # (docs/design-decisions.md, "World-model options of ours"). grid_extent: the metres the token grid covers
    # along X and Y, the ego at its centre (Occ3D-nuScenes: 200 voxels x 0.4 m).
    motion_compensation: bool = False
    grid_extent: tuple[float, float] = (80.0, 80.0)
    # Ours, off in OccWorld and CascadeOcc: the ego step read and planned is (x, y, yaw), the turn
    # included (occworlds.ego), so that motion compensation and the rollout's plan can rotate the grid.
    ego_yaw: bool = False

    nested_specs: ClassVar[dict[str, str]] = {"mixer": "mixer"}

    def __post_init__(self) -> None:
        if self.max_frames < 1:
            raise ConfigError(f"max_frames must be >= 1, got {self.max_frames}.")
        if len(self.grid_extent) != 2 or min(self.grid_extent) <= 0:
            raise ConfigError(f"grid_extent is the grid's (X, Y) size in metres, both > 0; got {self.grid_extent}.")


@register_base("forecaster")
class Forecaster(Component, abc.ABC):
    """Base class of forecasters; see the module docstring for the protocol."""

    Config = ForecasterConfig
    cfg: ForecasterConfig
    supports_cache: ClassVar[bool] = False  # forward(..., cache=RolloutCache()) runs incrementally
    # forward gives ForecastOutput.latents, and training calls denoising_loss instead of scoring logits
    predicts_latents: ClassVar[bool] = False

    @property
    def scales(self) -> tuple[TokenScale, ...]:
        return self.cfg.scales

    @property
    def pose_dims(self) -> int:
        """Columns of the ego steps it reads and plans: 2 (x, y), or 3 (x, y, yaw) with ``ego_yaw``."""
        return 3 if self.cfg.ego_yaw else 2

    def query_codes(self, x: torch.Tensor, rel_poses: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
        """What the scene queries of frames t read: their codes (B, T, C, h, w), moved into frame t+1's
        grid when ``motion_compensation`` is on."""
        return to_next_frame(x, rel_poses, self.cfg.grid_extent, mode) if self.cfg.motion_compensation else x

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

    def __call__(
        self,
        codes: list[torch.Tensor],
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        *,
        guide: Guide | None = None,
        cache: RolloutCache | None = None,
    ) -> ForecastOutput:
        """forward, between the input checks and the cache's count of the frames fed: both stay outside
        forward, so a compiled forward reads no count that changes from step to step. And guide()'s rule
        held for every forecaster, plugins included: guide(k, logits_k) returns frame t+1's codes of
        scale k (under teacher forcing, the target), so it may be asked only for a coarser scale, with
        the forecaster's own, final prediction of that scale. Asking for the scale being predicted reads
        its answer; the rule makes that an error, not a silent leak."""
        self.check_inputs(codes, rel_poses, commands, earlier=0 if cache is None else cache.frames)
        cached = {} if cache is None else {"cache": cache}  # forecasters without a cache take no such argument
        if guide is None:
            out = super().__call__(codes, rel_poses, commands, **cached)
        else:
            out = self._guided(codes, rel_poses, commands, guide, cached)
        if cache is not None:
            cache.advance(codes[0].shape[1])
        return out

    def _guided(
        self, codes: list[torch.Tensor], rel_poses: torch.Tensor, commands: torch.Tensor, guide: Guide, cached: dict
    ) -> ForecastOutput:
        asked: list[tuple[int, torch.Tensor, int]] = []

        def recorded(k: int, logits: torch.Tensor) -> torch.Tensor:
            asked.append((k, logits, logits._version))  # the version counter: changed in place later?
            return guide(k, logits)

        out = super().__call__(codes, rel_poses, commands, guide=recorded, **cached)
        for k, logits, version in asked:
            own = out.logits[k] if 0 <= k < len(out.logits) else None
            if k >= len(self.scales) - 1 or logits is not own or logits._version != version:
                raise InputError(
                    f"{type(self).__name__} asked guide({k}, ...) with other logits than its own final prediction "
                    f"of scale {k}, or for its finest scale: guide(k) returns frame t+1's codes of scale k, so it "
                    f"may only be asked for a coarser scale than the one being predicted ({len(self.scales)} "
                    "scales, coarse first), with that scale's logits as forward returns them."
                )
        return out

    def check_frames(self, frames: int, what: str) -> None:
        """The one check of a sequence's length: `frames` input frames (`what` says where they come from)
        must fit the temporal embeddings, ``max_frames`` of them."""
        if frames > self.cfg.max_frames:
            raise InputError(
                f"{what} exceed the forecaster's max_frames = {self.cfg.max_frames} (its temporal embeddings). "
                "Use a shorter window or fewer steps, or train a forecaster with a larger max_frames."
            )

    def check_inputs(
        self, codes: list[torch.Tensor], rel_poses: torch.Tensor, commands: torch.Tensor, earlier: int = 0
    ) -> None:
        """Raise a ``ValueError`` naming the problem unless the inputs fit this forecaster (`earlier`
        frames already fed through a cache)."""
        if len(codes) != len(self.scales):
            raise InputError(
                f"{type(self).__name__} forecasts {len(self.scales)} scale(s), got codes for {len(codes)}."
            )
        B, T = codes[0].shape[:2]
        for k, (c, scale) in enumerate(zip(codes, self.scales)):
            expected = (B, T, scale.code_dim, *scale.grid)
            if tuple(c.shape) != expected:
                raise InputError(f"codes of scale {k} must be {expected} (B, T, D, h, w), got {tuple(c.shape)}.")
        self.check_frames(earlier + T, f"{earlier + T} input frames")
        check_ego(rel_poses, commands, frames=T, pose_dims=self.pose_dims)
        if rel_poses.shape[0] != B:
            raise InputError(f"rel_poses has batch {rel_poses.shape[0]}, codes have batch {B}.")
