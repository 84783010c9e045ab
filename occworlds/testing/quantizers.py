"""The quantizer's checks."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from ..config import build, split_spec
from ..quantizers import Quantizer, QuantizerOutput
from .checks import Spec, _check, _common, _finite, _gradients, _require, _seeded

__all__ = ["check_quantizer"]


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
