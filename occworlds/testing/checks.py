"""What every kind's checks share: a named check, a requirement, the save/load round trip, the
checks common to every component (config, registry, fresh inputs, saved state)."""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ..config import build
from ..errors import OccworldsError
from ..hub import read_checkpoint
from ..models import from_pretrained

__all__ = ["ConformanceError", "Spec"]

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
