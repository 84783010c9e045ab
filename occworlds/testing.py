"""The conformance kit: the contract every quantizer, tokenizer, mixer and forecaster meets, built-in or plugin.

Call it from any pytest suite::

    from occworlds.testing import check_forecaster, check_mixer, check_model, check_quantizer, check_tokenizer

    def test_my_mixer_conforms():
        check_mixer("mypkg:wavenet")                  # a registered name, or a spec dict

    def test_a_world_model_with_it_trains():
        check_model("cascadeocc-tiny", forecaster={"mixer": {"type": "mypkg:wavenet"}})

Each function builds the component through the registry at two sizes and runs every check; the first
failure raises :class:`ConformanceError` naming the check and why. The checks: the component is a
subclass of its kind's base class; output shapes and dtypes at two sizes and two sequence lengths;
gradients reach every trainable parameter; the same seed builds the same weights and the same input
gives the same output; causality (perturbing a later frame never changes an earlier output; for a
tokenizer, frames are encoded independently); incremental computation (a mixer's ``step``, a caching
forecaster's ``RolloutCache``) equals the full pass; ``save_pretrained`` and ``from_pretrained``
record the registry's kind and give the same outputs; the config rebuilds the same architecture;
bf16 autocast runs and stays finite.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .config import build, split_spec
from .ego import ego_steps
from .errors import OccworldsError
from .forecasters.base import Forecaster, ForecastOutput, RolloutCache
from .hub import read_checkpoint
from .mixers.base import TemporalMixer
from .models import from_pretrained
from .quantizers import Quantizer, QuantizerOutput
from .tokenizers.base import Tokenizer, TokenizerOutput, TokenScale

__all__ = ["ConformanceError", "check_forecaster", "check_mixer", "check_model", "check_quantizer", "check_tokenizer"]

Spec = str | Mapping[str, Any]


class ConformanceError(OccworldsError, AssertionError):
    """A component that breaks its kind's protocol: the message says which check failed and why."""


@contextmanager
def _check(component: str, name: str) -> Iterator[None]:
    try:
        yield
    except ConformanceError:
        raise
    except _UnmetError as unmet:
        raise ConformanceError(f"{component} fails '{name}': {unmet}") from None
    except Exception as error:  # any failure inside a check is that check's verdict
        raise ConformanceError(f"{component} fails '{name}': {type(error).__name__}: {error}") from error


class _UnmetError(OccworldsError, AssertionError):
    """A requirement a check found unmet; the check names itself in the ConformanceError it becomes."""


def _require(condition: bool, why: str) -> None:
    if not condition:
        raise _UnmetError(why)


def _seeded(make: Callable[[], nn.Module], seed: int) -> nn.Module:
    torch.manual_seed(seed)
    return make()


def _roundtrip(module: nn.Module, kind: str) -> nn.Module:
    """`module` saved with ``save_pretrained`` and loaded back with ``occworlds.from_pretrained``, as a
    user would: config.json, the safetensors, the kind its registry entry gives."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = module.save_pretrained(Path(tmp) / "saved")
        saved_as = read_checkpoint(folder).kind
        _require(saved_as == kind, f"save_pretrained recorded kind {saved_as!r}, its registry says {kind!r}")
        return from_pretrained(folder)


def _common(
    component: str,
    kind: str,
    make: Callable[[], nn.Module],
    run: Callable[[nn.Module], Any],
    fresh: Callable[[nn.Module], Any],
    train: Callable[[nn.Module], Any],
) -> None:
    """Determinism, fresh inputs, save/load after training and the config roundtrip: the same for every
    kind. `run` maps an eval-mode module to a tensor or a list of tensors computed on fixed inputs,
    `fresh` the same on other inputs of the same shapes, and `train` makes one training-mode call (what
    updates running statistics, an EMA codebook and the like)."""

    def same(a: Any, b: Any) -> bool:
        a, b = (x if isinstance(x, (list, tuple)) else [x] for x in (a, b))
        return len(a) == len(b) and all(torch.equal(x, y) for x, y in zip(a, b))

    with _check(component, "determinism"):
        a, b = _seeded(make, 0).eval(), _seeded(make, 0).eval()
        other = b.state_dict()
        differ = sorted(set(a.state_dict()) ^ set(other))
        _require(not differ, f"two builds from the same config have different parameters: {differ[:6]}")
        for key, value in a.state_dict().items():
            _require(torch.equal(value, other[key]), f"the same seed built different values of {key!r}")
        with torch.no_grad():
            _require(same(run(a), run(a)), "the same input gave different outputs in eval mode")
            _require(same(run(a), run(b)), "two modules built with the same seed compute different outputs")
    with _check(component, "fresh inputs"), torch.no_grad():
        _require(
            same(fresh(a), fresh(_seeded(make, 0).eval())),
            "after a call, a call on new inputs of the same shapes returned other outputs than a new module "
            "computes on them: outputs kept from an earlier call (a cache keyed by shape?)",
        )
    with _check(component, "save/load after training"):
        trained = _seeded(make, 0)
        with torch.no_grad():
            for step in range(3):  # a few training-mode calls: statistics and EMA codebooks move
                torch.manual_seed(step)
                train(trained.train())
        loaded = _roundtrip(trained.eval(), kind)
        with torch.no_grad():
            _require(
                same(run(trained), run(loaded)),
                "after training calls, outputs changed across save_pretrained and from_pretrained: state kept "
                "outside the state dict (a buffer registered with persistent=False, a plain attribute)",
            )
            for module in (trained, loaded):  # training goes on alike from the reloaded state
                torch.manual_seed(9)
                train(module.train())
            _require(
                same(run(trained.eval()), run(loaded.eval())),
                "one more training call after save_pretrained and from_pretrained gave other outputs than "
                "without the roundtrip: training state (EMA counts, running statistics) was not saved",
            )
    with _check(component, "config roundtrip"):
        rebuilt = build(kind, a.config)
        _require(rebuilt.config == a.config, f"build({kind!r}, module.config) has config {rebuilt.config}")
        shapes = {k: tuple(v.shape) for k, v in a.state_dict().items()}
        _require({k: tuple(v.shape) for k, v in rebuilt.state_dict().items()} == shapes, "another state dict")


def _autocast_dtype(x: torch.Tensor, what: str) -> None:
    """Under bf16 autocast a float output is bf16, or float32 where the component computes in it."""
    _require(
        x.dtype in (torch.bfloat16, torch.float32),
        f"{what} is {x.dtype} under bf16 autocast: expected bfloat16 (or float32); the next layer would fail "
        "with mixed dtypes",
    )


def _gradients(component: str, module: nn.Module, loss: torch.Tensor) -> None:
    with _check(component, "gradients"):
        loss.backward()
        missing = [n for n, p in module.named_parameters() if p.requires_grad and p.grad is None]
        _require(not missing, f"no gradient reached {missing[:8]}")
        bad = [n for n, p in module.named_parameters() if p.grad is not None and not torch.isfinite(p.grad).all()]
        _require(not bad, f"non-finite gradients in {bad[:8]}")
        total = sum(float(p.grad.abs().sum()) for p in module.parameters() if p.grad is not None)
        _require(total > 0, "every gradient is zero")


def _repeatable(what: str, run: Callable[..., Any], *args: Any) -> Any:
    """`run(*args)` twice: the same result, or a failure that says the component draws random numbers."""
    first, second = run(*args), run(*args)
    pairs = zip(first, second) if isinstance(first, (list, tuple)) else [(first, second)]
    _require(
        all(torch.equal(x, y) for x, y in pairs),
        f"{what}: the same input gave different outputs in eval mode (random numbers in forward?)",
    )
    return first


def _batch_independent(alone: Any, together: Any, atol: float, what: str) -> None:
    """Sample 0's outputs computed alone and computed within a batch of others agree."""
    pairs = zip(alone, together) if isinstance(alone, (list, tuple)) else [(alone, together)]
    for x, y in pairs:
        diff = (x[:1].float() - y[:1].float()).abs().max()
        _require(diff <= atol, f"{what}: sample 0's output changed by {diff:.3g} with the other samples of its batch")


def _finite(x: torch.Tensor, what: str) -> None:
    _require(bool(torch.isfinite(x.float()).all()), f"{what} is not finite")


# ---- quantizers ----------------------------------------------------------------------------------
def check_quantizer(
    spec: Spec, *, shapes: Sequence[tuple[int, int]] = ((16, 8), (64, 4)), batch: int = 3, grid: tuple = (5, 4)
) -> None:
    """Run the kit on a quantizer at each (codebook_size, dim) of `shapes`, given as a tokenizer gives them."""
    name, fields = split_spec("quantizer", spec)
    component = f"quantizer {name!r}"
    for V, D in shapes:

        def make(V: int = V, D: int = D) -> Quantizer:
            return build("quantizer", {"type": name, **fields}, codebook_size=V, dim=D)

        with _check(component, "protocol"):
            model = _seeded(make, 0)
            _require(isinstance(model, Quantizer), f"{type(model).__name__} is not an occworlds Quantizer")
            _require(model.codebook_size == V, f"codebook_size is {model.codebook_size}, it was built with {V}")
            _require(
                tuple(model.codebook.shape) == (V, D), f"the codebook is {tuple(model.codebook.shape)}, not {(V, D)}"
            )
        g = torch.Generator().manual_seed(0)
        z = torch.randn(batch, D, *grid, generator=g)
        with _check(component, f"shapes with {V} codes of dim {D}"), torch.no_grad():
            out = model.eval()(z)
            _require(isinstance(out, QuantizerOutput), f"forward returned {type(out).__name__}")
            _require(out.quantized.shape == z.shape and out.quantized.dtype == z.dtype, "quantized is not z's shape")
            _require(out.indices.dtype == torch.long and tuple(out.indices.shape) == (batch, *grid), "indices' shape")
            _require(int(out.indices.min()) >= 0 and int(out.indices.max()) < V, "ids out of [0, codebook_size)")
            _require(out.loss.dim() == 0, "the loss is not a scalar")
            _finite(out.loss, "the loss")
            _require({"perplexity", "usage"} <= set(out.stats), f"stats {sorted(out.stats)} lack perplexity, usage")
        with _check(component, "quantized == embed(indices)"), torch.no_grad():
            diff = (out.quantized - model.embed(out.indices).movedim(-1, 1)).abs().max()
            _require(
                diff <= 1e-5,
                f"the quantized vectors differ from embed(indices) by {diff:.3g}: the decoder would train on other "
                "codes than a forecast's tokens give it",
            )
        with _check(component, "quantized == embed(indices) in training mode"), torch.no_grad():
            trial = _seeded(make, 0).train()
            trial(z)  # a first training call: initialisations (k-means) happen here
            book = trial.codebook.detach().clone()  # the codes before this call's own update
            trained = trial(z)
            diff = (trained.quantized - F.embedding(trained.indices, book).movedim(-1, 1)).abs().max()
            _require(
                diff <= 1e-4,
                f"in training mode the quantized vectors differ from the codes of their indices by {diff:.3g}: the "
                "decoder trains on other vectors than it is given at inference",
            )
        with _check(component, "batch independence"), torch.no_grad():
            alone = model(z[:1])
            _require(torch.equal(alone.indices, out.indices[:1]), "sample 0's ids changed with the rest of its batch")
        with _check(component, "gradients reach the input (straight through)"):
            model.train()
            x = z.clone().requires_grad_()
            trained = model(x)
            (trained.quantized.square().sum() + trained.loss).backward()
            _require(x.grad is not None and float(x.grad.abs().sum()) > 0, "no gradient reached the input vectors")
            _finite(trained.loss, "the training loss")
        if any(p.requires_grad for p in model.parameters()):
            model.zero_grad(set_to_none=True)
            trained = model(z)
            _gradients(component, model, trained.quantized.square().sum() + trained.loss)
        other = torch.randn(batch, D, *grid, generator=g)
        _common(
            component,
            "quantizer",
            make,
            lambda m, z=z: list(m(z)[:2]),
            lambda m, z=other: list(m(z)[:2]),
            lambda m, z=z: m(z),
        )
        with _check(component, "bf16 autocast"), torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            low = model.eval()(z.bfloat16())
            _require(low.quantized.dtype == torch.bfloat16, f"bf16 input came back as {low.quantized.dtype}")
            _require(torch.equal(low.indices, model(z.bfloat16().float()).indices), "bf16 changed the ids")


# ---- tokenizers ----------------------------------------------------------------------------------
def check_tokenizer(
    spec: Spec,
    *,
    grids: Sequence[tuple[int, int, int]] = ((16, 16, 4), (24, 16, 4)),
    frames: Sequence[int] = (1, 3),
    batch: int = 2,
) -> None:
    """Run the kit on a tokenizer at each grid of `grids` (its ``grid_size``) and each frame count."""
    name, fields = split_spec("tokenizer", spec)
    component = f"tokenizer {name!r}"
    for grid in grids:

        def make(grid: tuple[int, int, int] = grid) -> Tokenizer:
            return build("tokenizer", {"type": name, **fields, "grid_size": list(grid)})

        with _check(component, "protocol"):
            model = _seeded(make, 0)
            _require(isinstance(model, Tokenizer), f"{type(model).__name__} is not an occworlds Tokenizer")
            _require(len(model.scales) >= 1 and all(isinstance(s, TokenScale) for s in model.scales), "no scales")
        K, scales = model.num_classes, model.scales
        with _check(component, "codebooks() match the scales"):
            books = model.codebooks()
            _require(len(books) == len(scales), f"{len(books)} codebooks for {len(scales)} scales")
            for k, (book, s) in enumerate(zip(books, scales)):
                _require(
                    tuple(book.shape) == (s.codebook_size, s.code_dim),
                    f"the codebook of scale {k} is {tuple(book.shape)}, its scale promises "
                    f"({s.codebook_size}, {s.code_dim}) (codebook_size, code_dim)",
                )
        g = torch.Generator().manual_seed(0)
        for T in frames:
            occ = torch.randint(0, K, (batch, T, *grid), generator=g)
            with _check(component, f"shapes at grid {grid}, {T} frames"):
                model.eval()
                with torch.no_grad():
                    tokens = model.encode(occ)
                    _require(len(tokens) == len(scales), f"{len(tokens)} token grids for {len(scales)} scales")
                    for k, (t, s) in enumerate(zip(tokens, scales)):
                        _require(t.dtype == torch.long, f"tokens of scale {k} are {t.dtype}, not int64")
                        _require(tuple(t.shape) == (batch, T, *s.grid), f"tokens of scale {k}: {tuple(t.shape)}")
                        _require(int(t.min()) >= 0 and int(t.max()) < s.codebook_size, f"ids of scale {k} out of range")
                    codes = model.embed(tokens)
                    for k, (c, s) in enumerate(zip(codes, scales)):
                        _require(tuple(c.shape) == (batch, T, s.code_dim, *s.grid), f"codes of scale {k}: {c.shape}")
            with _check(component, f"quantize() and embed(encode()) agree at grid {grid}, {T} frames"):
                with torch.no_grad():
                    quantized = model.quantize(occ)
                for k, (q, c) in enumerate(zip(quantized, codes)):
                    _require(torch.equal(q.indices, tokens[k]), f"quantize().indices of scale {k} are not encode()'s")
                    diff = (q.codes.float() - c.float()).abs().max()
                    _require(
                        diff <= 1e-5,
                        f"quantize().codes of scale {k} differ from embed(encode()) by {diff:.3g}: training and "
                        "inference would see different codes",
                    )
            with _check(component, f"uint8 occupancy at grid {grid}, {T} frames"), torch.no_grad():
                # What the data gives (uint8) and what users give (int64) are the same occupancy.
                small = model.encode(occ.to(torch.uint8))
                _require(all(torch.equal(a, b) for a, b in zip(small, tokens)), "uint8 occupancy gave other tokens")
            with _check(component, f"decode at grid {grid}, {T} frames"), torch.no_grad():
                logits = model.decode(tokens)
                _require(tuple(logits.shape) == (batch, T, *grid, K), f"decoded logits: {tuple(logits.shape)}")
                _finite(logits, "the decoded logits")
                direct = model.decode_codes(codes)
                _require(tuple(direct.shape) == tuple(logits.shape), f"decode_codes gave {tuple(direct.shape)}")
            with _check(component, f"batch independence at grid {grid}, {T} frames"), torch.no_grad():
                for k, (alone, together) in enumerate(zip(model.encode(occ[:1]), tokens)):
                    # Convolutions pick kernels by batch size, so a near tie may flip; a leak flips most.
                    changed = float((alone != together[:1]).float().mean())
                    _require(
                        changed <= 0.01,
                        f"encode: {changed:.0%} of sample 0's tokens of scale {k} changed with its batch",
                    )
                # 1e-3: decoding a frame alone or beside others differs by up to 1e-4 (oneDNN's kernels)
                _batch_independent(model.decode([t[:1] for t in tokens]), logits, 1e-3, "decode")
                _batch_independent(model.decode_codes([c[:1] for c in codes]), direct, 1e-3, "decode_codes")
            with _check(component, f"training forward at grid {grid}, {T} frames"):
                model.train()
                out = model(occ)
                _require(isinstance(out, TokenizerOutput), f"forward returned {type(out).__name__}")
                _require(out.loss.dim() == 0, "the loss is not a scalar")
                _finite(out.loss, "the loss")
        model.zero_grad(set_to_none=True)
        _gradients(component, model, model(torch.randint(0, K, (batch, frames[-1], *grid), generator=g)).loss)
        occ = torch.randint(0, K, (batch, 2, *grid), generator=g)
        with _check(component, "causality (frames are encoded independently)"):
            model.eval()
            changed = occ.clone()
            changed[:, 1] = torch.randint(0, K, changed[:, 1].shape, generator=g)
            with torch.no_grad():
                before, after = model.encode(occ), model.encode(changed)
            for k, (a, b) in enumerate(zip(before, after)):
                _require(torch.equal(a[:, 0], b[:, 0]), f"changing frame 1 changed frame 0's tokens of scale {k}")
        other = torch.randint(0, K, occ.shape, generator=g, dtype=torch.uint8)
        _common(
            component,
            "tokenizer",
            make,
            lambda m, occ=occ: m.decode(m.encode(occ)),
            lambda m, occ=other: m.decode(m.encode(occ)),
            lambda m, occ=occ: m(occ),
        )
        with _check(component, "bf16 autocast"):
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
                tokens = model.eval().encode(occ)
                logits = model.decode(tokens)
            _require(all(int(t.min()) >= 0 and int(t.max()) < s.codebook_size for t, s in zip(tokens, scales)), "ids")
            _autocast_dtype(logits, "the decoded logits")
            _finite(logits, "bf16 logits")


# ---- mixers --------------------------------------------------------------------------------------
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
            with _check(component, f"incremental step at {T} frames"), torch.no_grad():
                cache: dict[str, torch.Tensor] = {}
                first = mixer.step(query[:, :2], context[:, :2], cache)  # two frames, then one at a time
                rest = [mixer.step(query[:, t : t + 1], context[:, t : t + 1], cache) for t in range(2, T)]
                dtypes = {x.dtype for x in (first, *rest)}
                _require(dtypes == {out.dtype}, f"step() returns {sorted(map(str, dtypes))}, forward() {out.dtype}")
                diff = (torch.cat([first, *rest], 1) - out).abs().max()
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
            cache = {}
            stepped = [
                mixer.step(query[:, :2], context[:, :2], cache),
                mixer.step(query[:, 2:3], context[:, 2:3], cache),
            ]
            for x in stepped:
                _autocast_dtype(x, "step()'s output")


# ---- forecasters ---------------------------------------------------------------------------------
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
            with _check(component, "incremental forward with a RolloutCache"), torch.no_grad():
                full = _forecast(forecaster, codes, guides, poses, commands)
                cache, parts = RolloutCache(), []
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


# ---- a whole world model -------------------------------------------------------------------------
def check_model(spec: Spec, *, grid: tuple[int, int, int] = (32, 32, 4), steps: int = 8, **overrides: Any) -> None:
    """Build a world model (a preset or config, with `overrides`) on a small `grid`, fit its forecaster
    to two windows of a synthetic scene for `steps` AdamW steps (the loss must fall by 30 %) and
    forecast 3 frames from 3."""
    from .data import OccupancyWindows, SynthConfig, collate_windows, synthesize
    from .models import build_model

    name = spec if isinstance(spec, str) else spec.get("type", "model")
    component = f"model {name!r}"
    with _check(component, "build"):
        model = build_model(
            spec, **{**overrides, "tokenizer": {**overrides.get("tokenizer", {}), "grid_size": list(grid)}}
        )
    with tempfile.TemporaryDirectory() as tmp:
        index = synthesize(tmp, 1, config=SynthConfig(grid_size=grid, frames=8), progress=False)
        batch = collate_windows([OccupancyWindows(index, 6, mode="sequential")[i] for i in range(2)])
    # The occupancy as the data gives it (uint8), as `occworlds forecast` and the evaluation pass it on.
    occ, poses, commands = batch["occ"], ego_steps(batch, model.pose_dims), batch["commands"]
    with _check(component, "training"):
        torch.manual_seed(0)
        optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=2e-3)
        losses = []
        for _ in range(steps):
            torch.manual_seed(0)  # the same draw every step: a denoising loss then measures the fit, not its noise
            loss = model(occ, poses, commands).loss
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        _require(losses[-1] < 0.7 * losses[0], f"the loss went {losses[0]:.3f} -> {losses[-1]:.3f} in {steps} steps")
    with _check(component, "forecast"), torch.no_grad():
        out = model.eval().forecast(occ[:, :3], poses[:, :3], commands, steps=3)
        _require(tuple(out.occupancy.shape) == (2, 3, *grid), f"occupancy {tuple(out.occupancy.shape)}")
        _require(tuple(out.trajectory.shape) == (2, 3, 2), f"trajectory {tuple(out.trajectory.shape)}")
