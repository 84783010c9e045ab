"""The temporal mixer's checks."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..config import build, split_spec
from ..mixers.base import TemporalMixer
from ..rollout_cache import RolloutCache
from .checks import (
    Spec,
    _autocast_dtype,
    _batch_independent,
    _check,
    _common,
    _finite,
    _gradients,
    _repeatable,
    _require,
    _seeded,
)

__all__ = ["check_mixer"]


def check_mixer(
    spec: Spec,
    *,
    sizes: Sequence[tuple[int, int, int]] = ((16, 24, 2), (8, 8, 1)),
    lengths: Sequence[int] = (3, 6, 16),
    batch: int = 3,
    atol: float = 1e-5,
) -> None:
    """Run the kit on a mixer at each ``(dim, context_dim, num_heads)`` of `sizes` and each length (the
    longest, 16, covers the forecasters' 15 input frames: a mixer that looks ahead only on long
    sequences fails there)."""
    name, fields = split_spec("mixer", spec)
    component = f"mixer {name!r}"
    for dim, context_dim, heads in sizes:

        def make(dim: int = dim, context_dim: int = context_dim, heads: int = heads) -> TemporalMixer:
            config = {"type": name, **fields, "dim": dim, "context_dim": context_dim, "num_heads": heads}
            return build("mixer", config)

        with _check(component, "protocol"):
            mixer = _seeded(make, 0).eval()
            _require(isinstance(mixer, TemporalMixer), f"{type(mixer).__name__} is not an occworlds TemporalMixer")
        g = torch.Generator().manual_seed(0)
        for T in lengths:
            query, context = torch.randn(batch, T, dim, generator=g), torch.randn(batch, T, context_dim, generator=g)
            with _check(component, f"shapes at dim {dim}, context {context_dim}, {T} frames"), torch.no_grad():
                out = mixer(query, context)
                _require(tuple(out.shape) == (batch, T, dim), f"output {tuple(out.shape)}")
                _require(out.dtype == query.dtype, f"output dtype {out.dtype}")
                _finite(out, "the output")
            with _check(component, f"determinism at {T} frames"), torch.no_grad():
                _repeatable("mixer(query, context)", mixer, query, context)
            with _check(component, f"fresh inputs at {T} frames"), torch.no_grad():
                new = torch.randn(query.shape, generator=g), torch.randn(context.shape, generator=g)
                _require(
                    torch.equal(mixer(*new), _seeded(make, 0).eval()(*new)),
                    "after a call, a call on new inputs of the same shapes returned other outputs than a new module "
                    "computes on them: outputs kept from an earlier call (a cache keyed by shape?)",
                )
            with _check(component, f"batch independence at {T} frames"), torch.no_grad():
                _batch_independent(mixer(query[:1], context[:1]), out, atol, "mixer(query, context)")
            with _check(component, f"causality at {T} frames"), torch.no_grad():
                for t in range(T - 1):
                    q, c = query.clone(), context.clone()
                    q[:, t + 1 :] += torch.randn(q[:, t + 1 :].shape, generator=g)
                    c[:, t + 1 :] += torch.randn(c[:, t + 1 :].shape, generator=g)
                    diff = (mixer(q, c)[:, : t + 1] - out[:, : t + 1]).abs().max()
                    _require(diff <= atol, f"changing frames > {t} changed the output at frame <= {t} by {diff:.3g}")
            for kind, cache in (("growing", RolloutCache()), ("static", RolloutCache(T))):
                with _check(component, f"incremental step at {T} frames, {kind} cache"), torch.no_grad():
                    stepped = _stepped(mixer, query, context, cache, T)
                    dtypes = {x.dtype for x in stepped}
                    _require(dtypes == {out.dtype}, f"step() returns {sorted(map(str, dtypes))}, forward() {out.dtype}")
                    diff = (torch.cat(stepped, 1) - out).abs().max()
                    _require(diff <= atol, f"step() frame by frame differs from forward() by {diff:.3g}")
        query, context = (
            torch.randn(batch, lengths[-1], dim, generator=g),
            torch.randn(batch, lengths[-1], context_dim, generator=g),
        )
        trained = _seeded(make, 0).train()
        _gradients(
            component, trained, (trained(query, context) * torch.randn(batch, lengths[-1], dim, generator=g)).sum()
        )
        other = torch.randn(query.shape, generator=g), torch.randn(context.shape, generator=g)
        _common(
            component,
            "mixer",
            make,
            lambda m, q=query, c=context: m(q, c),
            lambda m, q=other[0], c=other[1]: m(q, c),
            lambda m, q=query, c=context: m(q, c),
        )
        with _check(component, "bf16 autocast"), torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            low = mixer(query, context)
            _autocast_dtype(low, "the output")
            _finite(low, "the bf16 output")
            for x in _stepped(mixer, query, context, RolloutCache(), 3):
                _autocast_dtype(x, "step()'s output")


def _stepped(
    mixer: TemporalMixer, query: torch.Tensor, context: torch.Tensor, cache: RolloutCache, frames: int
) -> list[torch.Tensor]:
    """``step`` over the first `frames` frames, two and then one at a time, as a rollout feeds them."""
    outputs = []
    for a, b in ((0, 2), *((t, t + 1) for t in range(2, frames))):
        outputs.append(mixer.step(query[:, a:b], context[:, a:b], cache.slot(mixer)))
        cache.advance(b - a)
    return outputs
