"""Training checkpoints that never lose work: written atomically, several kept, corrupt ones skipped.

A checkpoint is a folder ``step-00001234/`` with ``model.safetensors`` (the trained weights),
``training.safetensors`` (optimizer moments, RNG states, EMA weights) and ``state.json`` (step,
epoch, position in the epoch, scheduler and scaler state, the optimizer's hyperparameters, the
resolved config). No pickle: everything is tensors or JSON. The folder is written under a temporary
name, fsynced and renamed, so a crash mid-save leaves the previous checkpoint as the newest.

Whatever the moment of a crash, a complete checkpoint stays on disk and :func:`latest_checkpoint`
finds it: a step that already has a complete folder is never written twice, and a folder replaced
(a corrupt one saved again) survives as ``.step-N.old`` until its successor is in place, from which
:func:`recover` restores it. ``recover`` also removes the temporary folders of killed saves.
"""

from __future__ import annotations

import json
import logging
import random
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file

from .._io import atomic_folder, save_safetensors
from ..errors import InputError

__all__ = ["CheckpointMismatchError", "latest_checkpoint", "load_checkpoint", "recover", "save_checkpoint"]

logger = logging.getLogger(__name__)


class CheckpointMismatchError(InputError):
    """A training checkpoint that does not belong to the run resuming from it."""


def _flatten_optimizer(state: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors, scalars = {}, {}
    for index, param_state in state["state"].items():
        for name, value in param_state.items():
            if torch.is_tensor(value):
                tensors[f"optimizer.{index}.{name}"] = value.detach().cpu().contiguous()
            else:
                scalars[f"{index}.{name}"] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        if key.startswith("optimizer."):
            _, index, name = key.split(".", 2)
            state.setdefault(int(index), {})[name] = value
    for key, value in meta["scalars"].items():
        index, name = key.split(".", 1)
        state.setdefault(int(index), {})[name] = value
    return {"state": dict(sorted(state.items())), "param_groups": meta["param_groups"]}  # safetensors sorts keys


def rng_state() -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Every random generator's state, as tensors and JSON."""
    tensors = {"rng.torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        for i, s in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"rng.cuda.{i}"] = s
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_py = random.getstate()
    meta = {"numpy": [kind, keys.tolist(), pos, has_gauss, gauss], "python": [version, list(internal), gauss_py]}
    return tensors, meta


def set_rng_state(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    torch.set_rng_state(tensors["rng.torch"])
    cuda = [tensors[k] for k in sorted(tensors) if k.startswith("rng.cuda.")]
    if cuda and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(cuda)
    kind, keys, pos, has_gauss, gauss = meta["numpy"]
    np.random.set_state((kind, np.array(keys, dtype=np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_py = meta["python"]
    random.setstate((version, tuple(internal), gauss_py))


def save_checkpoint(
    folder: Path,
    step: int,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    state: dict[str, Any],
    *,
    ema: torch.nn.Module | None = None,
    keep: int = 3,
) -> Path:
    """Write ``folder/step-XXXXXXXX`` atomically (unless that step is already there, complete) and delete
    all but the newest `keep` checkpoints."""
    final = folder / f"step-{step:08d}"
    if final.is_dir() and _readable(final):  # a resumed or finished run: the same state, already safe
        _rotate(folder, keep)
        return final
    with atomic_folder(final) as tmp:
        weights = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_safetensors(weights, tmp / "model.safetensors")
        tensors, optim_meta = _flatten_optimizer(optimizer.state_dict())
        rng_tensors, rng_meta = rng_state()
        tensors.update(rng_tensors)
        if ema is not None:
            tensors.update({f"ema.{k}": v.detach().cpu().contiguous() for k, v in ema.state_dict().items()})
        save_safetensors(tensors, tmp / "training.safetensors")
        (tmp / "state.json").write_text(json.dumps({**state, "step": step, "optimizer": optim_meta, "rng": rng_meta}))
    _rotate(folder, keep)
    return final


def _rotate(folder: Path, keep: int) -> None:
    for old in sorted(folder.glob("step-*"))[:-keep]:
        shutil.rmtree(old, ignore_errors=True)


def recover(folder: Path) -> list[Path]:
    """After a crash: restore each complete ``.step-N.old`` whose ``step-N`` is missing or incomplete
    (a replacement that never finished), and remove every other leftover of a killed save (temporary
    folders, superseded ``.old`` copies). Returns what was removed. Call it while holding the run."""
    removed = []
    for old in sorted(folder.glob(".step-*.old")):
        final = folder / old.name[1 : -len(".old")]
        if _readable(old) and not (final.is_dir() and _readable(final)):
            shutil.rmtree(final, ignore_errors=True)
            old.rename(final)
            logger.warning("restored %s from the copy an interrupted save left (%s)", final, old.name)
    for leftover in sorted(folder.glob(".step-*")):
        shutil.rmtree(leftover, ignore_errors=True)
        removed.append(leftover)
    return removed


def _readable(checkpoint: Path) -> bool:
    try:
        json.loads((checkpoint / "state.json").read_text())
        for name in ("model.safetensors", "training.safetensors"):
            load_file(str(checkpoint / name))
        return True
    except (OSError, json.JSONDecodeError, SafetensorError, ValueError):
        return False


def latest_checkpoint(folder: Path) -> Path | None:
    """The newest readable checkpoint; a corrupt newest one is skipped with a warning."""
    for checkpoint in sorted(folder.glob("step-*"), reverse=True):
        if _readable(checkpoint):
            return checkpoint
        warnings.warn(
            f"checkpoint {checkpoint} is corrupt or incomplete; falling back to the previous one.",
            RuntimeWarning,
            stacklevel=2,
        )
    return None


def load_checkpoint(
    checkpoint: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer, ema: torch.nn.Module | None = None
) -> dict[str, Any]:
    """Restore model, optimizer, EMA and RNG states in place; return the rest of the state."""
    state = json.loads((checkpoint / "state.json").read_text())
    try:
        model.load_state_dict(load_file(str(checkpoint / "model.safetensors")), strict=True)
    except RuntimeError as error:  # missing, unexpected or reshaped keys
        raise CheckpointMismatchError(
            f"{checkpoint} was written by another architecture ({str(error).splitlines()[0].rstrip(':.')}); "
            f"train into another output folder, or start this one afresh without --resume."
        ) from error
    tensors = load_file(str(checkpoint / "training.safetensors"))
    optimizer.load_state_dict(_unflatten_optimizer(tensors, state["optimizer"]))
    if ema is not None:
        ema.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("ema.")}, strict=True)
    set_rng_state(tensors, state["rng"])
    return state
