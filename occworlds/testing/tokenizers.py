"""The tokenizer's checks."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..config import build, split_spec
from ..tokenizers.base import Tokenizer, TokenizerOutput, TokenScale
from .checks import (
    Spec,
    _autocast_dtype,
    _batch_independent,
    _check,
    _common,
    _finite,
    _gradients,
    _require,
    _seeded,
)

__all__ = ["check_tokenizer"]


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
