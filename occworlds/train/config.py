"""Training configs: a recipe file (YAML or JSON) validated into dataclasses, with command-line overrides."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from ..config import Config, ConfigError, load_config_file
from ..precision import Precision
from .recipes import recipe_path

__all__ = ["TRACKERS", "DataConfig", "OptimConfig", "TrainConfig", "apply_overrides", "load_recipe"]


TRACKERS = ("tensorboard", "mlflow")  # where a run's records can go besides metrics.jsonl (train/logs.py)


@dataclass(kw_only=True)
class DataConfig(Config):
    """Where a recipe's data comes from and how it is windowed, split and loaded."""

    root: str  # dataset folder holding index.json (see docs/data.md)
    window: int = 10  # frames per training sample (OccWorld: 10 for the tokenizer, 16 for the world model)
    draws_per_scene: int = 5  # random windows per scene per epoch (OccWorld: 5)
    cache: str | None = None  # folder of the decoded frame cache; None reads the npz files
    workers: int = 0  # DataLoader worker processes
    val_root: str | None = None  # validation dataset, evaluated after every `val_every` epochs
    val_limit: int | None = 16  # validation windows per evaluation (None: all)


@dataclass(kw_only=True)
class OptimConfig(Config):
    """OccWorld's optimisation: AdamW, a cosine schedule stepped per iteration (timm CosineLRScheduler)."""

    lr: float = 1e-3
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 200  # OccWorld: 200 for the tokenizer, 50 for the world model
    warmup_lr: float = 1e-6
    min_lr: float = 1e-6
    grad_clip: float = 35.0  # max gradient norm; 0 disables
    # torch's fused AdamW kernel (CPU and CUDA): a faster optimizer step, equal up to float rounding;
    # off by default so that the published runs reproduce bit for bit (docs/performance.md).
    fused: bool = False
    # The learning-rate schedule's length in optimizer steps; None: every step of `epochs`. `--max-steps N`
    # sets it with `max_steps`, so a short run ends its schedule; `max_steps` alone stops a long one early.
    schedule_steps: int | None = None


@dataclass(kw_only=True)
class TrainConfig(Config):
    """A training recipe: the stage, the model, the data, the optimizer and schedule, checkpoints and logging."""

    stage: Literal["tokenizer", "world-model"]
    model: str | dict  # a model preset or config; the tokenizer stage trains its tokenizer
    data: DataConfig
    optim: OptimConfig = field(default_factory=OptimConfig)
    epochs: int = 200
    max_steps: int | None = None  # stop after this many optimizer steps (the schedule still spans `epochs`)
    batch_size: int = 1  # per process
    grad_accum: int = 1  # micro-batches per optimizer step
    precision: Precision = "fp32"  # fp16 needs CUDA (with a gradient scaler)
    ema_decay: float | None = None  # keep an exponential moving average of the weights
    compile: bool = False  # torch.compile the training forward
    # Recompute the activations of every transformer layer, U-Net block and tokenizer stage in the
    # backward pass instead of keeping them: the same gradients for less memory and about one more
    # forward pass per step (occworlds.layers.set_activation_checkpointing; docs/performance.md).
    activation_checkpointing: bool = False
    # Stage 2: keep the frozen tokenizer's tokens of each training frame in memory, up to this many GiB,
    # instead of quantizing every window at every step (train/token_cache.py); 0 turns it off.
    token_cache_gib: float = 0.0
    # Steps of fitting a world model's agent forecaster (model.agent_forecaster) on the training split's
    # boxes, 8 windows a step, before stage 2 trains the rest (occworlds.train.agent_fit): seconds on a CPU.
    agent_steps: int = 6000
    seed: int = 0
    log_every: int = 10  # optimizer steps between log lines
    checkpoint_every: int = 500  # optimizer steps between checkpoints (and one at the end)
    keep_checkpoints: int = 3
    val_every: int | None = None  # epochs between validations (needs data.val_root)
    # Where the records go besides metrics.jsonl: "tensorboard" (<out>/tensorboard) and "mlflow" (mlflow_uri,
    # default a file store at <out>/mlruns); one not installed is said once and left out (train/logs.py).
    trackers: tuple[str, ...] = ("tensorboard",)
    mlflow_uri: str | None = None
    out: str = "runs/run"

    def __post_init__(self) -> None:
        if self.batch_size < 1 or self.grad_accum < 1 or self.epochs < 1:
            raise ConfigError("batch_size, grad_accum and epochs must be >= 1.")
        if self.token_cache_gib < 0 or (self.token_cache_gib and self.stage != "world-model"):
            raise ConfigError(
                f"token_cache_gib={self.token_cache_gib} caches a frozen tokenizer's tokens in the world-model stage: "
                "give it a size in GiB there, or 0."
            )
        if self.agent_steps < 0:
            raise ConfigError(
                f"agent_steps is a number of steps, >= 0 (0: the forecaster's start), got {self.agent_steps}."
            )
        unknown = sorted(set(self.trackers) - set(TRACKERS))
        if unknown:
            raise ConfigError(
                f"trackers {unknown} unknown: choose among {list(TRACKERS)} (or [] for metrics.jsonl alone)."
            )


def flat_recipe(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A recipe's dotted keys: {"optim": {"lr": 1}} -> {"optim.lr": 1}; the model spec stays whole."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and name != "model":
            out.update(flat_recipe(value, f"{name}."))
        else:
            out[name] = value
    return out


def _set(tree: dict[str, Any], dotted: str, value: Any) -> None:
    keys = dotted.split(".")
    node = tree
    for key in keys[:-1]:
        if isinstance(node.get(key), str):  # a preset name: `model.tokenizer.x=1` refines the preset
            node[key] = {"type": node[key]}
        elif not isinstance(node.get(key), dict):
            node[key] = {}
        node = node[key]
    node[keys[-1]] = value


def apply_overrides(recipe: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``key.sub=value`` overrides (values parsed as YAML scalars: 5e-4, true, [1, 2], null)."""
    out = copy.deepcopy(recipe)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"Override {item!r} is not key=value (e.g. optim.lr=5e-4).")
        key, text = item.split("=", 1)
        _set(out, key.strip(), yaml.safe_load(text))
    return out


def load_recipe(path: str | Path, overrides: list[str] | None = None, **fields: Any) -> TrainConfig:
    """A validated :class:`TrainConfig` from a recipe file (or a shipped recipe's name), `overrides` and
    explicit `fields`."""
    path = recipe_path(path)
    recipe = apply_overrides(load_config_file(path), overrides or [])
    for key, value in fields.items():
        if value is not None:
            recipe[key] = value
    return TrainConfig.from_dict(recipe, owner=f"recipe {Path(path).name}")
