"""Stage 2's start: the trained tokenizer a world model is built over, checked and loaded.

OccWorld trains the world model with its tokenizer frozen (``freeze_dict`` vae=True); trained without a
trained tokenizer it learns nothing (OccWorld issue #4), so a tokenizer is required, and it must be the
architecture of the model's, trained, on the occupancy of this run's data.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..config import split_spec
from ..hub import default_zoo, load_weights, read_checkpoint
from ..models import WorldModel, build_model
from .errors import TrainingError

__all__ = ["load_trained_tokenizer"]


def _tokenizer_checkpoint(path: str | Path | None) -> tuple[Path, bool]:
    """The tokenizer's checkpoint path, and whether the zoo vouches for its training."""
    if path is None:
        raise TrainingError(
            "A world model needs a trained tokenizer (trained without one, OccWorld reaches IoU 0: its issue #4). "
            "Train one first with `occworlds train tokenizer --config ...`, then pass --tokenizer <out>/final."
        )
    zoo = default_zoo()
    if not Path(path).exists() and str(path) in zoo:  # a lone weights file: its header has no card
        return zoo.locate(str(path)), True
    if not Path(path).exists():
        raise TrainingError(
            f"The tokenizer {path} does not exist: pass the `final` folder of a tokenizer run "
            "(e.g. runs/synthetic-v1/tokenizer/final), a saved occworlds model or a zoo name (occworlds zoo list)."
        )
    return Path(path), False


def load_trained_tokenizer(model: WorldModel, path: str | Path | None, data_root: str) -> dict[str, Any]:
    """Load the trained tokenizer at `path` (a tokenizer run's ``final``, a saved world model, a zoo name)
    into `model`, frozen, and make the model's config hold its config; that config."""
    path, published = _tokenizer_checkpoint(path)
    info = read_checkpoint(path)
    if info.kind not in ("tokenizer", "model"):
        raise TrainingError(f"{path} holds a {info.kind}, not a tokenizer or a world model with one.")
    tokenizer = model.tokenizer
    config = info.config if info.kind == "tokenizer" else info.config["tokenizer"]
    ours = tokenizer.config
    if config.get("type") == ours["type"]:  # fields added since it was saved take their defaults
        config = {"type": config["type"], **tokenizer.Config.from_dict(split_spec("tokenizer", config)[1]).to_dict()}
    # Stage 1's loss settings are not architecture: the world model records the tokenizer's own.
    loss_fields = tokenizer.Config.STAGE1_LOSS_FIELDS
    diff = sorted(k for k in set(config) | set(ours) if k not in loss_fields and config.get(k) != ours.get(k))
    if diff:
        raise TrainingError(
            f"The tokenizer at {path} does not match this model's: they differ in {diff}. "
            "Train the world model with the recipe the tokenizer was trained with, or retrain the tokenizer."
        )
    training = info.card.get("training", {})
    if not (published or training.get("steps", 0) > 0 or training.get("source")):
        raise TrainingError(
            f"The tokenizer at {path} was never trained (its card records no training). Train it first."
        )
    tokenizer.cfg = tokenizer.Config.from_dict(split_spec("tokenizer", config)[1])
    model.cfg = model.cfg.replace(tokenizer=config)
    if info.occupancy is not None:  # the data it was trained on must be the data of this run
        try:
            info.occupancy.check_fits(tokenizer.occupancy, f"The data at {data_root}")
        except ValueError as error:
            raise TrainingError(f"{error} (the tokenizer at {path} was trained on other occupancy)") from None
    weights = path / "model.safetensors" if path.is_dir() else path
    if info.kind == "tokenizer":
        load_weights(tokenizer, weights)
    else:
        donor = build_model(info.config)
        load_weights(donor, weights)
        tokenizer.load_state_dict(donor.tokenizer.state_dict())
    tokenizer.requires_grad_(False)
    return config
