"""The forecaster's checks."""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import torch

from ..config import build, split_spec
from ..forecasters.base import Forecaster, ForecastOutput, RolloutCache
from ..tokenizers.base import TokenScale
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

__all__ = ["check_forecaster"]


def _scales(grids: Sequence[tuple[int, int]]) -> tuple[TokenScale, ...]:
    return tuple(TokenScale(grid=g, codebook_size=16 + 8 * k, code_dim=8) for k, g in enumerate(grids))


def _forecaster_inputs(
    layout: Sequence[TokenScale], batch: int, T: int, g: torch.Generator
) -> tuple[list[torch.Tensor], list[torch.Tensor], torch.Tensor, torch.Tensor]:
    """Codes, the guidance codes (frame t+1 at each scale), rel_poses and one-hot commands of T frames."""
    codes = [torch.randn(batch, T, s.code_dim, *s.grid, generator=g) for s in layout]
    guides = [torch.randn(batch, T, s.code_dim, *s.grid, generator=g) for s in layout]
    poses = torch.randn(batch, T, 2, generator=g)
    commands = torch.nn.functional.one_hot(torch.randint(0, 3, (batch, T), generator=g), 3).float()
    return codes, guides, poses, commands


def _forecast(
    module: Forecaster,
    codes: list[torch.Tensor],
    guides: list[torch.Tensor],
    poses: torch.Tensor,
    commands: torch.Tensor,
    cache: RolloutCache | None = None,
) -> ForecastOutput:
    cached = {} if cache is None else {"cache": cache}
    return module(codes, poses, commands, guide=lambda scale, _logits: guides[scale], **cached)


def _predictions(out: ForecastOutput) -> list[torch.Tensor]:
    """What a forecaster predicts of the next frames, per scale: its logits, or a latent forecaster's latents."""
    return out.logits if out.latents is None else out.latents


def _forecaster_causal(
    forecaster: Forecaster,
    inputs: tuple[list[torch.Tensor], list[torch.Tensor], torch.Tensor, torch.Tensor],
    out: ForecastOutput,
    cuts: Sequence[int],
    g: torch.Generator,
    atol: float,
) -> None:
    """For each cut t, perturb every input of frames > t and require the predictions (logits or latents)
    and poses of frames <= t unchanged."""
    codes, guides, poses, commands = inputs
    for t in cuts:
        changed = [[x.clone() for x in xs] for xs in (codes, guides)]
        for x in changed[0] + changed[1]:
            x[:, t + 1 :] += torch.randn(x[:, t + 1 :].shape, generator=g)
        p, c = poses.clone(), commands.clone()
        p[:, t + 1 :] += 1.0
        c[:, t + 1 :] = c[:, t + 1 :].roll(1, -1)
        other = _forecast(forecaster, changed[0], changed[1], p, c)
        for k, (a, b) in enumerate(zip(_predictions(out), _predictions(other))):
            diff = (a[:, : t + 1] - b[:, : t + 1]).abs().max()
            _require(diff <= atol, f"changing frames > {t} changed scale {k}'s predictions at <= {t} by {diff:.3g}")
        diff = (out.poses[:, : t + 1] - other.poses[:, : t + 1]).abs().max()
        _require(diff <= atol, f"changing frames > {t} changed the poses at <= {t} by {diff:.3g}")


def check_forecaster(
    spec: Spec,
    *,
    scales: Sequence[Sequence[tuple[int, int]]] = (((8, 8),), ((12, 8),)),
    lengths: Sequence[int] = (2, 4),
    batch: int = 2,
    atol: float = 1e-4,
) -> None:
    """Run the kit on a forecaster for each token layout of `scales` (a list of grids per scale,
    coarse first; e.g. ``[((4, 4), (8, 8)), ((3, 2), (6, 4))]`` for two scales) and each length.

    The guidance a multi-scale forecaster asks for is a fixed input of the check: the codes of frame
    t+1 at the coarser scale, as under teacher forcing; causality perturbs it with the other inputs.
    """
    name, fields = split_spec("forecaster", spec)
    component = f"forecaster {name!r}"
    for grids in scales:
        layout = _scales(grids)

        def make(layout: tuple[TokenScale, ...] = layout) -> Forecaster:
            return build("forecaster", {"type": name, **fields, "scales": [s.to_dict() for s in layout]})

        with _check(component, "protocol"):
            forecaster = _seeded(make, 0).eval()
            _require(isinstance(forecaster, Forecaster), f"{type(forecaster).__name__} is not an occworlds Forecaster")
        g = torch.Generator().manual_seed(0)
        for T in lengths:
            codes, guides, poses, commands = _forecaster_inputs(layout, batch, T, g)
            with _check(component, f"shapes at grids {list(grids)}, {T} frames"), torch.no_grad():
                out = _forecast(forecaster, codes, guides, poses, commands)
                _require(isinstance(out, ForecastOutput), f"forward returned {type(out).__name__}")
                predictions = _predictions(out)
                _require(len(predictions) == len(layout), f"{len(predictions)} predictions for {len(layout)} scales")
                for k, (lg, s) in enumerate(zip(predictions, layout)):
                    channels = s.code_dim if forecaster.predicts_latents else s.codebook_size
                    _require(tuple(lg.shape) == (batch, T, channels, *s.grid), f"predictions {k}: {tuple(lg.shape)}")
                    _finite(lg, f"the predictions of scale {k}")
                M = forecaster.cfg.num_modes
                _require(tuple(out.poses.shape) == (batch, T, M, 2), f"poses {tuple(out.poses.shape)}")
                _require(all(p.shape == out.poses.shape for p in out.scale_poses), "scale_poses of another shape")
            with _check(component, f"determinism at {T} frames"), torch.no_grad():
                call = (forecaster, codes, guides, poses, commands)
                _repeatable("the forecast", lambda *a: _predictions(_forecast(*a)), *call)
            with _check(component, f"batch independence at {T} frames"), torch.no_grad():
                first = [x[:1] for x in codes], [x[:1] for x in guides], poses[:1], commands[:1]
                alone = _forecast(forecaster, *first)
                together = [*_predictions(out), out.poses]
                _batch_independent([*_predictions(alone), alone.poses], together, atol, "the forecast")
            with _check(component, f"causality at {T} frames"), torch.no_grad():
                _forecaster_causal(forecaster, (codes, guides, poses, commands), out, range(T - 1), g, atol)
        # Every other length up to max_frames, each cut at its first, middle and last frame: together the
        # last cuts visit every position, and a look-ahead that starts at some length is met there.
        for T in sorted(set(range(2, forecaster.cfg.max_frames + 1)) - set(lengths)):
            inputs = _forecaster_inputs(layout, 1, T, g)
            with _check(component, f"causality at {T} frames"), torch.no_grad():
                cuts = sorted({0, T // 2, T - 2})
                _forecaster_causal(forecaster, inputs, _forecast(forecaster, *inputs), cuts, g, atol)
        if forecaster.supports_cache:
            codes, guides, poses, commands = _forecaster_inputs(layout, batch, lengths[-1], g)
            with torch.no_grad():
                full = _forecast(forecaster, codes, guides, poses, commands)
            for kind, cache in (("growing", RolloutCache()), ("static", RolloutCache(lengths[-1]))):
                with _check(component, f"incremental forward with a {kind} RolloutCache"), torch.no_grad():
                    parts = []
                    for a, b in ((0, 2), *((t, t + 1) for t in range(2, lengths[-1]))):  # two frames, then one by one
                        part = [x[:, a:b] for x in codes], [x[:, a:b] for x in guides], poses[:, a:b], commands[:, a:b]
                        parts.append(_forecast(forecaster, *part, cache=cache))
                    for k, lg in enumerate(_predictions(full)):
                        diff = (torch.cat([_predictions(p)[k] for p in parts], 1) - lg).abs().max()
                        _require(diff <= atol, f"scale {k}'s predictions differ from the full pass by {diff:.3g}")
                    diff = (torch.cat([p.poses for p in parts], 1) - full.poses).abs().max()
                    _require(diff <= atol, f"the poses differ from the full pass by {diff:.3g}")
        codes, guides, poses, commands = _forecaster_inputs(layout, batch, lengths[-1], g)
        trained = _seeded(make, 0).train()
        if trained.predicts_latents:  # trained by its denoising loss, on the guidance codes as targets
            error, planned = trained.denoising_loss(codes, guides, poses, commands)
            loss = error + planned.square().sum()
        else:
            out = _forecast(trained, codes, guides, poses, commands)
            weights = [torch.randn(lg.shape, generator=g) for lg in out.logits]
            loss = sum((lg * w).sum() for lg, w in zip(out.logits, weights)) + sum(
                p.square().sum() for p in out.scale_poses
            )
        _gradients(component, trained, loss)

        def run(module: Forecaster, args: tuple = (codes, guides, poses, commands)) -> list[torch.Tensor]:
            out = _forecast(module, *args)
            return [*_predictions(out), out.poses]

        fresh_inputs = _forecaster_inputs(layout, batch, lengths[-1], g)
        _common(component, "forecaster", make, run, partial(run, args=fresh_inputs), run)
        with _check(component, "bf16 autocast"), torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            out = _forecast(forecaster, codes, guides, poses, commands)
            for k, lg in enumerate(_predictions(out)):
                _autocast_dtype(lg, f"the predictions of scale {k}")
                _finite(lg, f"the bf16 predictions of scale {k}")
            _autocast_dtype(out.poses, "the poses")
            _finite(out.poses, "the bf16 poses")
