"""The tokenizer protocol that every scene tokenizer, plugins included, implements.

A tokenizer turns occupancy ``(B, T, X, Y, Z)`` into one token grid per scale and back::

    tokens = tokenizer.encode(occ)          # [LongTensor (B, T, h_k, w_k)], coarse scale first
    logits = tokenizer.decode(tokens)       # (B, T, X, Y, Z, K)
    codes = tokenizer.embed(tokens)         # [(B, T, D_k, h_k, w_k)]: what a forecaster consumes
    out = tokenizer(occ)                    # TokenizerOutput: logits, tokens, loss, losses, stats

Implement :meth:`Tokenizer.quantize`, :meth:`Tokenizer.decode_codes`, :meth:`Tokenizer.codebooks` and
the config's :meth:`TokenizerConfig.token_scales` (which :attr:`Tokenizer.scales` reads); everything else
is provided, and :meth:`Tokenizer.build_quantizer` builds each scale's quantizer from the config. Frames
are tokenized independently.
"""

from __future__ import annotations

import abc
import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import torch
from einops import rearrange

from .._utils import check_allocation
from ..component import Component
from ..config import Config, ConfigError, build
from ..contract import OccupancySpec, check_occupancy
from ..errors import IncompleteComponentError, InputError
from ..quantizers import Quantizer, QuantizerOutput, squared_distances
from ..registry import register_base
from .losses import lovasz_softmax, voxel_cross_entropy

__all__ = ["QuantizedScale", "TokenScale", "Tokenizer", "TokenizerConfig", "TokenizerOutput", "lookup_codes"]


def lookup_codes(ids: torch.Tensor, codebook: torch.Tensor) -> torch.Tensor:
    """Token ids (B, T, h, w) -> code vectors (B, T, D, h, w) from a (V, D) codebook."""
    return rearrange(torch.nn.functional.embedding(ids, codebook), "b t h w d -> b t d h w")


@dataclass(kw_only=True)
class TokenScale(Config):
    """One scale of tokens: its grid, codebook size V and code dimension D."""

    grid: tuple[int, int]
    codebook_size: int
    code_dim: int


class QuantizedScale(NamedTuple):
    """Everything quantization produced at one scale."""

    indices: torch.Tensor  # (B, T, h, w) int64
    codes: torch.Tensor  # (B, T, D, h, w) code vectors, straight-through in training
    features: torch.Tensor  # (B, T, D, h, w) the continuous vectors that were quantized
    loss: torch.Tensor  # () VQ loss
    stats: dict[str, torch.Tensor]  # perplexity, usage, ...

    @classmethod
    def of(cls, q: QuantizerOutput, features: torch.Tensor, batch: int) -> QuantizedScale:
        """A quantizer's output on (B*T, D, h, w) `features`, as the tokenizer gives it: (B, T, ...)."""
        per_frame = "(b t) d h w -> b t d h w"
        return cls(
            indices=rearrange(q.indices, "(b t) h w -> b t h w", b=batch),
            codes=rearrange(q.quantized, per_frame, b=batch),
            features=rearrange(features, per_frame, b=batch),
            loss=q.loss,
            stats=q.stats,
        )


class TokenizerOutput(NamedTuple):
    """A tokenizer's reconstruction pass: logits, tokens, the stage-1 loss and its terms, codebook statistics."""

    logits: torch.Tensor  # (B, T, X, Y, Z, K) reconstruction logits
    tokens: list[torch.Tensor]  # [(B, T, h_k, w_k)], coarse first
    loss: torch.Tensor  # () weighted stage-1 loss
    losses: dict[str, torch.Tensor]  # unweighted terms: recon (cross-entropy), lovasz, vq
    stats: dict[str, torch.Tensor]  # codebook statistics per scale: "perplexity/0", "usage/0", ...


@dataclass(kw_only=True)
class TokenizerConfig(Config):
    """Fields every tokenizer has: the label space and grid, and the stage-1 loss (OccWorld's weights)."""

    num_classes: int = 18
    free_class: int = 17
    grid_size: tuple[int, int, int] = (200, 200, 16)
    recon_weight: float = 10.0  # cross-entropy over all classes, free included
    lovasz_weight: float = 1.0
    vq_weight: float = 1.0
    class_weights: tuple[float, ...] | None = None  # per-class cross-entropy weights; None = uniform
    # The quantizer spec of every scale, or a tuple of one per scale, coarse first ("vq": OccWorld's).
    quantizer: str | dict | tuple[str | dict, ...] = "vq"

    nested_specs: ClassVar[dict[str, str]] = {"quantizer": "quantizer"}

    # How stage 1 weighs its losses: a world model takes them from its trained tokenizer, whatever its
    # recipe says, since they do not change the architecture.
    STAGE1_LOSS_FIELDS: ClassVar[tuple[str, ...]] = ("recon_weight", "lovasz_weight", "vq_weight", "class_weights")

    def __post_init__(self) -> None:
        if not 0 <= self.free_class < self.num_classes:
            raise ConfigError(f"free_class {self.free_class} must be a class id below num_classes {self.num_classes}.")
        if len(self.grid_size) != 3 or min(self.grid_size) < 1:
            raise ConfigError(f"grid_size is (X, Y, Z) voxels, each >= 1; got {self.grid_size}.")
        try:  # one frame's class logits, float32: the decoder's output, and the least the tokenizer holds
            X, Y, Z = self.grid_size
            check_allocation(X * Y * Z * self.num_classes, 4, f"A grid of {X} x {Y} x {Z} voxels")
        except ValueError as error:
            raise ConfigError(str(error)) from None
        if self.class_weights is not None and len(self.class_weights) != self.num_classes:
            raise ConfigError(
                f"class_weights has {len(self.class_weights)} entries; expected num_classes = {self.num_classes}."
            )

    def token_scales(self) -> tuple[TokenScale, ...]:
        """The token scales this config produces, coarse first, computed without building the model."""
        raise IncompleteComponentError(f"{type(self).__qualname__} must define token_scales().")

    def quantizer_specs(self) -> list[Mapping[str, Any]]:
        """The quantizer spec of each scale, coarse first."""
        n = len(self.token_scales())
        if not isinstance(self.quantizer, tuple):
            return [self.quantizer] * n
        if len(self.quantizer) != n:
            raise ConfigError(
                f"quantizer has {len(self.quantizer)} specs; expected one for all scales or one per scale ({n})."
            )
        return list(self.quantizer)

    @classmethod
    def upgrade(cls, data: dict[str, Any]) -> dict[str, Any]:
        quantizer = data.get("quantizer")
        if isinstance(quantizer, Mapping) and "type" not in quantizer:
            data["quantizer"] = _format2_quantizer(quantizer)
        return data


# Checkpoints of format 2 (occworlds 0.1) hold one quantizer class's options, without a type.
_FORMAT2_QUANTIZER = dict(
    beta=1.0, legacy=True, ema=False, decay=0.99, eps=1e-5, kmeans_init=False, kmeans_iters=10,
    dead_code_threshold=0.0, usage_decay=0.99,
)  # fmt: skip


def _format2_quantizer(options: Mapping[str, Any]) -> dict[str, Any]:
    """The spec of the quantizer that a format-2 tokenizer's options described: ``ema-vq`` or ``vq``."""
    spec = {**_FORMAT2_QUANTIZER, **options}
    if spec.pop("ema"):
        del spec["legacy"]
        return {"type": "ema-vq", **spec}
    del spec["decay"], spec["eps"]
    return {"type": "vq", **spec}


@register_base("tokenizer")
class Tokenizer(Component, abc.ABC):
    """Base class of scene tokenizers. See the module docstring for the protocol."""

    Config = TokenizerConfig
    cfg: TokenizerConfig

    def __init_subclass__(cls, **kwargs: object) -> None:
        # The one boundary of the occupancy contract: whoever calls quantize (encode, forward, the world
        # model, a user), the implementation receives checked int64 class ids, whatever the caller held
        # (uint8 from the data, int64 from users), so that an embedding lookup on them works everywhere.
        super().__init_subclass__(**kwargs)
        if "quantize" in cls.__dict__:
            implemented = cls.__dict__["quantize"]

            @functools.wraps(implemented)
            def quantize(self: Tokenizer, occ: torch.Tensor) -> list[QuantizedScale]:
                return implemented(self, self.check_input(occ))

            cls.quantize = quantize

    @property
    def scales(self) -> tuple[TokenScale, ...]:
        """Token scales, coarse first."""
        return self.cfg.token_scales()

    @property
    def num_classes(self) -> int:
        return self.cfg.num_classes

    @property
    def grid_size(self) -> tuple[int, int, int]:
        return self.cfg.grid_size

    @property
    def occupancy(self) -> OccupancySpec:
        """The occupancy this tokenizer expects: that of its training data, recorded in its checkpoint,
        or (untrained) Occ3D's conventions at its grid (:meth:`OccupancySpec.for_grid`)."""
        spec = self.__dict__.get("_occupancy")
        return spec or OccupancySpec.for_grid(self.grid_size, self.num_classes, self.cfg.free_class)

    @occupancy.setter
    def occupancy(self, spec: OccupancySpec) -> None:
        built = (self.grid_size, self.num_classes, self.cfg.free_class)
        if (spec.grid_size, spec.num_classes, spec.free_class) != built:
            raise InputError(
                f"An occupancy spec of grid {spec.grid_size}, {spec.num_classes} classes (free {spec.free_class}) "
                f"does not fit a tokenizer built for {built[0]}, {built[1]} classes (free {built[2]})."
            )
        self._occupancy = spec

    # ---- to implement ----------------------------------------------------------------------
    @abc.abstractmethod
    def quantize(self, occ: torch.Tensor) -> list[QuantizedScale]:
        """(B, T, X, Y, Z) int64 ids, checked (:meth:`check_input`: the base converts whatever integer
        dtype the caller gave) -> one :class:`QuantizedScale` per scale, coarse first."""

    @abc.abstractmethod
    def decode_codes(self, codes: list[torch.Tensor]) -> torch.Tensor:
        """[(B, T, D_k, h_k, w_k)] code vectors, coarse first -> (B, T, X, Y, Z, K) logits."""

    @abc.abstractmethod
    def codebooks(self) -> list[torch.Tensor]:
        """[(V_k, D_k)] code vectors of every scale, coarse first."""

    # ---- provided --------------------------------------------------------------------------
    def build_quantizer(self, k: int) -> Quantizer:
        """The quantizer of scale `k` (coarse first), built from its spec with the scale's codebook shape."""
        scale = self.scales[k]
        spec = self.cfg.quantizer_specs()[k]
        return build("quantizer", spec, codebook_size=scale.codebook_size, dim=scale.code_dim)

    def check_input(self, occ: torch.Tensor) -> torch.Tensor:
        """`occ` checked against this tokenizer's occupancy, as int64 class ids."""
        check_occupancy(occ, num_classes=self.num_classes, expected=self.occupancy)
        return occ.long()

    def encode(self, occ: torch.Tensor) -> list[torch.Tensor]:
        """(B, T, X, Y, Z) ids -> [LongTensor (B, T, h_k, w_k)], coarse first."""
        return [scale.indices for scale in self.quantize(occ)]

    def embed(self, tokens: list[torch.Tensor]) -> list[torch.Tensor]:
        """[(B, T, h_k, w_k)] ids -> [(B, T, D_k, h_k, w_k)] code vectors."""
        self._check_tokens(tokens)
        return [lookup_codes(ids, book) for ids, book in zip(tokens, self.codebooks())]

    def decode(self, tokens: list[torch.Tensor]) -> torch.Tensor:
        """[(B, T, h_k, w_k)] ids -> (B, T, X, Y, Z, K) logits."""
        return self._decode(self.embed(tokens))

    def _decode(self, codes: list[torch.Tensor]) -> torch.Tensor:
        """decode_codes on contiguous codes; without gradients one frame at a time, so that a frame's
        logits never depend on the frames decoded beside it.

        The convolutions' kernels are chosen by batch size and memory layout (oneDNN, cuDNN): decoding 6
        frames at once differed from decoding each alone by up to 1e-4 in the logits (3e-4 with the
        channels-last views an embedding lookup gives). Alone, the peak memory is one frame's too.
        """
        codes = [c.contiguous() for c in codes]
        B, T = codes[0].shape[:2]
        if torch.is_grad_enabled() or B * T == 1:
            return self.decode_codes(codes)
        frames = [rearrange(c, "b t ... -> (b t) 1 ...") for c in codes]
        out = None
        for i in range(B * T):
            logits = self.decode_codes([f[i : i + 1] for f in frames])  # (1, 1, X, Y, Z, K)
            out = logits.new_empty((B * T, *logits.shape[1:])) if out is None else out
            out[i] = logits[0]
        return rearrange(out, "(b t) 1 ... -> b t ...", b=B)

    def code_affinities(self, vectors: list[torch.Tensor]) -> list[torch.Tensor]:
        """``-||v - e_j||^2 / s`` of every vector to every code: [(B, T, D_k, h_k, w_k)] -> [(B, T, V_k, h_k, w_k)].

        `s` is the codebook's spacing, the mean squared distance from each code to its nearest other
        code, so one unit means the same at every scale: codebooks of different norms (measured: 0.3 at
        the coarse scales of a trained tiny VQ-VAE-2, 37 at its finest) would otherwise be near-uniform
        at some scales and one-hot at others.
        """
        out = []
        for vecs, book in zip(vectors, self.codebooks()):
            B, T, _, h, _ = vecs.shape
            out.append(rearrange(_affinities(vecs, book), "(b t h w) v -> b t v h w", b=B, t=T, h=h))
        return out

    def soft_labels(self, features: list[torch.Tensor], temperature: float) -> list[torch.Tensor]:
        """Soft token targets ``softmax(-||f - e_j||^2 / (temperature * s))`` (RQ-Transformer, Lee et al.
        2022), `s` the codebook's spacing (:meth:`code_affinities`): [(B, T, D_k, h_k, w_k)] continuous
        vectors -> [(B, T, h_k, w_k, V_k)] distributions, contiguous: each token's V_k probabilities
        side by side, as the softmax computes them and the loss reads them."""
        out = []
        for f, book in zip(features, self.codebooks()):
            B, T, _, h, w = f.shape
            out.append((_affinities(f, book) / temperature).softmax(-1).view(B, T, h, w, -1))
        return out

    def forward(self, occ: torch.Tensor) -> TokenizerOutput:
        """Reconstruct `occ` through the quantized bottleneck and compute OccWorld's stage-1 loss."""
        occ = self.check_input(occ)
        quantized = self.quantize(occ)
        logits = self._decode([q.codes for q in quantized])
        weights = None if self.cfg.class_weights is None else logits.new_tensor(self.cfg.class_weights).float()
        losses = {
            "recon": voxel_cross_entropy(logits, occ, weights),
            "lovasz": lovasz_softmax(logits.float().softmax(-1), occ),
            "vq": torch.stack([q.loss for q in quantized]).sum(),
        }
        loss = (
            self.cfg.recon_weight * losses["recon"]
            + self.cfg.lovasz_weight * losses["lovasz"]
            + self.cfg.vq_weight * losses["vq"]
        )
        stats = {f"{name}/{k}": value for k, q in enumerate(quantized) for name, value in q.stats.items()}
        return TokenizerOutput(logits, [q.indices for q in quantized], loss, losses, stats)

    def _check_tokens(self, tokens: list[torch.Tensor]) -> None:
        scales = self.scales
        if len(tokens) != len(scales):
            raise InputError(f"Expected {len(scales)} token grids (one per scale, coarse first), got {len(tokens)}.")
        for k, (ids, scale) in enumerate(zip(tokens, scales)):
            if ids.dim() != 4 or tuple(ids.shape[2:]) != tuple(scale.grid):
                raise InputError(
                    f"Tokens of scale {k} must be (B, T, {scale.grid[0]}, {scale.grid[1]}), got {tuple(ids.shape)}."
                )
            if ids.dtype.is_floating_point:
                raise InputError(f"Tokens of scale {k} must be integer ids, got {ids.dtype}.")


def _affinities(vectors: torch.Tensor, book: torch.Tensor) -> torch.Tensor:
    """(B, T, D, h, w) vectors, (V, D) codes -> (B T h w, V) ``-||v - e_j||^2 / s``, `s` the codebook's
    spacing (:meth:`Tokenizer.code_affinities`)."""
    book = book.float()
    between = squared_distances(book, book).fill_diagonal_(float("inf"))
    spacing = between.min(1).values.mean().clamp_min(1e-12)
    return -squared_distances(rearrange(vectors.float(), "b t d h w -> (b t h w) d"), book) / spacing
