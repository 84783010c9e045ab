"""One training engine for both stages: the tokenizer (reconstruction), then the world model.

OccWorld trains its VQ-VAE first and then the world model with the tokenizer frozen (``freeze_dict``
vae=True); a world model trained without a trained tokenizer learns nothing (OccWorld issue #4), so
the second stage requires one. Everything the field's repos make hard is handled here: one CPU, one
GPU or a torchrun cluster (DistributedDataParallel), bf16 / fp16, gradient accumulation, an EMA of the
weights, exact resume from atomic checkpoints, and a clean stop on SIGTERM / SIGINT.
"""

from __future__ import annotations

import json
import logging
import math
import random
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from timm.scheduler import CosineLRScheduler
from timm.utils import ModelEmaV3
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from .._io import atomic_write
from .._version import __version__
from ..cards import limitations
from ..config import build
from ..data import OccupancyWindows, SceneIndexError, collate_windows, data_occupancy, dataset_of
from ..ego import ego_steps
from ..hub import CheckpointError, load_weights, read_checkpoint, save_pretrained
from ..layers import set_activation_checkpointing
from ..metrics import EvaluationReport
from ..models import WorldModel, build_model
from ..models.factory import resolve_model_config
from ..precision import autocast
from ..tokenizers import Tokenizer
from ..zoo import default_zoo
from .checkpoint import latest_checkpoint, load_checkpoint, recover, save_checkpoint
from .config import TrainConfig
from .distributed import EpochSampler, setup_distributed
from .lock import RunLock, RunLockedError

__all__ = ["TrainSummary", "Trainer", "TrainingError"]

logger = logging.getLogger(__name__)


class TrainingError(RuntimeError):
    """A run that cannot start or go on, with what to do about it."""


@dataclass
class TrainSummary:
    """What a finished (or resumed and finished) run reports: steps, losses, time and the saved model."""

    stage: str
    steps: int
    epochs_done: float
    seconds: float
    samples_per_second: float
    final_loss: float | None
    checkpoint: str | None
    exported: str | None
    stopped_early: bool = False
    validation: dict[str, float] = field(default_factory=dict)
    validated_at: tuple[int, float] | None = None  # (step, epoch) of `validation`

    def table(self) -> str:
        rows = [
            ("stage", self.stage),
            ("optimizer steps", self.steps),
            ("epochs", f"{self.epochs_done:.2f}"),
            ("wall time", f"{self.seconds:.0f} s"),
            ("samples / s", f"{self.samples_per_second:.2f}"),
            ("final loss", "-" if self.final_loss is None else f"{self.final_loss:.4f}"),
            ("checkpoint", self.checkpoint or "-"),
            ("exported model", self.exported or "-"),
        ]
        if self.validated_at is not None:
            step, epoch = self.validated_at
            rows.append(("validated at", f"step {step} (epoch {epoch:.2f})"))
        rows += [(f"val {k}", f"{v:.2f}") for k, v in self.validation.items()]
        if self.stopped_early:
            rows.append(("stopped", "on a signal; resume with --resume"))
        width = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


# Recipe fields a resumed run may change: they do not alter what is trained.
RESUMABLE_CHANGES = frozenset(
    {"max_steps", "log_every", "checkpoint_every", "keep_checkpoints", "val_every", "out", "activation_checkpointing"}
    | {"data.workers", "data.cache", "data.val_root", "data.val_limit"}
)


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}; the model spec stays whole."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and name != "model":
            out.update(_flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def _logged_step(line: str) -> int | None:
    """The step of a metrics.jsonl line; None for a line torn by a kill mid-write."""
    try:
        return int(json.loads(line).get("step", 0))
    except (json.JSONDecodeError, AttributeError, TypeError, ValueError):
        return None


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _fields(spec: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in spec.items() if k != "type"}


def _is_oom(error: BaseException) -> bool:
    text = str(error).lower()
    return isinstance(error, torch.OutOfMemoryError) or "out of memory" in text or "can't allocate memory" in text


class Trainer:
    """Trains the tokenizer or the world model of ``config.model`` on ``config.data``.

    Args:
        config: the validated recipe.
        tokenizer: the trained tokenizer for the world-model stage: a folder exported by the tokenizer
            stage (``<out>/final``) or any saved occworlds model whose tokenizer matches.
        resume: continue from the newest readable checkpoint in ``<out>/checkpoints``; a recipe that
            differs from the checkpoint's in what trains is refused, listing the fields.
        allow_recipe_change: resume even so; the exported card then records both values of each field.
        device: ``"cpu"``, ``"cuda"``...; default CUDA when available.
        progress: show a progress bar (rank 0 only).

    The run folder has one writer: a second Trainer on it, in any process, fails at once naming the
    holder (:mod:`occworlds.train.lock`) until this one finishes :meth:`fit`.
    """

    def __init__(
        self,
        config: TrainConfig,
        *,
        tokenizer: str | Path | None = None,
        resume: bool = False,
        allow_recipe_change: bool = False,
        device: str | None = None,
        progress: bool = True,
    ) -> None:
        self.cfg = config
        self.ctx = setup_distributed(device)
        self.out = Path(config.out)
        self.progress = progress and self.ctx.main
        self.allow_recipe_change = allow_recipe_change
        self.recipe_changes: dict[str, dict[str, Any]] = {}
        _seed_everything(config.seed)
        if config.precision == "fp16" and self.ctx.device.type != "cuda":
            raise TrainingError("precision fp16 needs CUDA (it uses a gradient scaler); use bf16 on the CPU.")

        try:
            self.windows = OccupancyWindows(
                config.data.root,
                config.data.window,
                draws_per_scene=config.data.draws_per_scene,
                seed=config.seed,
                cache=config.data.cache,
            )
        except SceneIndexError as error:
            raise TrainingError(f"data.root={config.data.root!r}: {error}") from error
        self.sampler = EpochSampler(
            len(self.windows), config.batch_size, seed=config.seed, rank=self.ctx.rank, world_size=self.ctx.world_size
        )
        self.loader = DataLoader(
            self.windows,
            batch_size=config.batch_size,
            sampler=self.sampler,
            num_workers=config.data.workers,
            collate_fn=collate_windows,
            # Its own generator: a DataLoader otherwise draws a worker seed from the global RNG at every
            # epoch start, and a run resumed mid-epoch would then drift from an uninterrupted one.
            generator=torch.Generator().manual_seed(config.seed),
        )

        self.model_config = resolve_model_config(config.model)
        if config.stage == "world-model":
            self.module: torch.nn.Module = build_model(self.model_config)
        else:  # the tokenizer alone, as its own config builds it (an EMA codebook takes no gradient)
            self.module = build("tokenizer", self.model_config["tokenizer"])
        self._check_grid()
        if config.stage == "world-model":
            self._load_tokenizer(tokenizer)
        self.module.to(self.ctx.device).train()
        set_activation_checkpointing(self.module, config.activation_checkpointing)

        params = [p for p in self.module.parameters() if p.requires_grad]
        opt = config.optim
        self.optimizer = torch.optim.AdamW(
            params, lr=opt.lr, betas=opt.betas, weight_decay=opt.weight_decay, fused=opt.fused or None
        )
        self.steps_per_epoch = self.sampler.batches_per_epoch // config.grad_accum
        if self.steps_per_epoch == 0:
            raise TrainingError(
                f"grad_accum {config.grad_accum} exceeds the {self.sampler.batches_per_epoch} batches of an epoch."
            )
        self.total_steps = self.steps_per_epoch * config.epochs
        self.scheduler = CosineLRScheduler(
            self.optimizer,
            t_initial=self.total_steps,
            lr_min=opt.min_lr,
            warmup_t=opt.warmup_steps,
            warmup_lr_init=opt.warmup_lr,
            t_in_epochs=False,
        )
        self.scaler = torch.amp.GradScaler("cuda") if config.precision == "fp16" else None
        self.ema = ModelEmaV3(self.module, decay=config.ema_decay) if config.ema_decay else None
        self.train_module: torch.nn.Module = self.module
        if self.ctx.world_size > 1:
            ids = [self.ctx.local_rank] if self.ctx.device.type == "cuda" else None
            self.train_module = DistributedDataParallel(self.module, device_ids=ids)
        if config.compile:
            self.train_module = torch.compile(self.train_module)

        self.step, self.epoch, self.position = 0, 0, 0  # optimizer steps; epoch; micro-batches into the epoch
        self.checkpoints = self.out / "checkpoints"
        try:  # from here on this run writes into its folder: alone
            self._lock = RunLock(self.out) if self.ctx.main else None
        except RunLockedError as error:
            raise TrainingError(str(error)) from None
        try:
            if self.ctx.main and self.checkpoints.is_dir():
                for leftover in recover(self.checkpoints):
                    logger.info("removed %s, left by an interrupted save", leftover)
            if resume:
                self._resume()
        except BaseException:
            if self._lock is not None:
                self._lock.release()
            raise
        self._stop = False

    # ---- set-up ------------------------------------------------------------------------------
    @property
    def tokenizer(self) -> Tokenizer:
        """The tokenizer being trained (stage 1) or the frozen one the world model uses (stage 2)."""
        return self.module.tokenizer if isinstance(self.module, WorldModel) else self.module

    def _check_grid(self) -> None:
        if self.cfg.stage == "world-model":
            self.windows.index.require_poses("training a world model")
        data_grid, model_grid = tuple(self.windows.index.grid_size), tuple(self.tokenizer.grid_size)
        if data_grid != model_grid:
            raise TrainingError(
                f"The data at {self.cfg.data.root} has a {data_grid} grid but the model expects {model_grid}: "
                f"set model.tokenizer.grid_size={list(data_grid)} or use a dataset of the model's grid."
            )
        try:  # what the tokenizer learns is this data's occupancy; its checkpoints record it
            self.tokenizer.occupancy = data_occupancy(self.windows.index)
        except ValueError as error:
            raise TrainingError(f"The data at {self.cfg.data.root} does not fit the model: {error}") from None

    def _load_tokenizer(self, path: str | Path | None) -> None:
        if path is None:
            raise TrainingError(
                "A world model needs a trained tokenizer (trained without one, OccWorld reaches IoU 0: its issue #4). "
                "Train one first with `occworlds train tokenizer --config ...`, then pass --tokenizer <out>/final."
            )
        zoo = default_zoo()
        published = not Path(path).exists() and str(path) in zoo  # a pretrained model's tokenizer, by zoo name
        if published:  # a lone weights file, whose header has no card: the catalogue vouches for its training
            path = zoo.locate(str(path))
        if not Path(path).exists():
            raise TrainingError(
                f"The tokenizer {path} does not exist: pass the `final` folder of a tokenizer run "
                "(e.g. runs/synthetic-v1/tokenizer/final), a saved occworlds model or a zoo name (occworlds zoo list)."
            )
        info = read_checkpoint(path)
        if info.kind not in ("tokenizer", "model"):
            raise TrainingError(f"{path} holds a {info.kind}, not a tokenizer or a world model with one.")
        config = info.config if info.kind == "tokenizer" else info.config["tokenizer"]
        ours = self.tokenizer.config
        if config.get("type") == ours["type"]:  # fields added since it was saved take their defaults
            config = {"type": config["type"], **self.tokenizer.Config.from_dict(_fields(config)).to_dict()}
        # Stage 1's loss settings are not architecture: the world model records the tokenizer's own.
        loss_fields = self.tokenizer.Config.STAGE1_LOSS_FIELDS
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
        self._adopt_tokenizer_config(config)
        weights = Path(path) / "model.safetensors" if Path(path).is_dir() else Path(path)
        if info.occupancy is not None:  # the data it was trained on must be the data of this run
            try:
                info.occupancy.check_fits(self.tokenizer.occupancy, f"The data at {self.cfg.data.root}")
            except ValueError as error:
                raise TrainingError(f"{error} (the tokenizer at {path} was trained on other occupancy)") from None
        if info.kind == "tokenizer":
            load_weights(self.tokenizer, weights)
        else:
            donor = build_model(info.config)
            load_weights(donor, weights)
            self.tokenizer.load_state_dict(donor.tokenizer.state_dict())
        self.tokenizer.requires_grad_(False)

    def _adopt_tokenizer_config(self, config: dict[str, Any]) -> None:
        """Make the world model's config hold the loaded tokenizer's `config` (its stage-1 loss settings)."""
        assert isinstance(self.module, WorldModel)
        tokenizer = self.module.tokenizer
        tokenizer.cfg = tokenizer.Config.from_dict(_fields(config))
        self.module.cfg = self.module.cfg.replace(tokenizer=config)
        self.model_config = {**self.model_config, "tokenizer": config}

    def _resume(self) -> None:
        checkpoint = latest_checkpoint(self.checkpoints)
        if checkpoint is None:
            logger.info("no checkpoint in %s: starting from scratch", self.checkpoints)
            return
        state = load_checkpoint(checkpoint, self.module, self.optimizer, None if self.ema is None else self.ema.module)
        self._check_recipe(state.get("config", {}), checkpoint)
        self.step, self.epoch, self.position = state["step"], state["epoch"], state["position"]
        if self.ctx.main:
            self._truncate_metrics(self.step)
        self.scheduler.load_state_dict(state["scheduler"])
        if self.scaler is not None and state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        if self.ctx.main:
            logger.info("resumed from %s (step %d, epoch %d)", checkpoint, self.step, self.epoch)

    def _check_recipe(self, saved: dict[str, Any], checkpoint: Path) -> None:
        """Refuse to resume under a recipe that trains differently from the checkpoint's (or record the
        change, with allow_recipe_change): the card must describe what was trained."""
        before, after = _flatten(saved), _flatten(self.cfg.to_dict())
        changed = {
            key: {"checkpoint": before.get(key), "now": after.get(key)}
            for key in sorted(set(before) | set(after))
            if before.get(key) != after.get(key) and key not in RESUMABLE_CHANGES
        }
        if changed and not self.allow_recipe_change:
            listed = "; ".join(f"{k}: {v['checkpoint']!r} -> {v['now']!r}" for k, v in list(changed.items())[:6])
            raise TrainingError(
                f"{checkpoint} was trained with another recipe ({listed}). Resume with the checkpoint's recipe, "
                "train into another folder, or pass --allow-recipe-change (the card then records both)."
            )
        self.recipe_changes = changed

    def _truncate_metrics(self, step: int) -> None:
        """Drop the log lines of steps after `step`: they are redone, and each step appears once."""
        path = self.out / "metrics.jsonl"
        if not path.is_file():
            return
        lines = path.read_text().splitlines(keepends=True)
        kept = [line for line in lines if (logged := _logged_step(line)) is not None and logged <= step]
        if len(kept) != len(lines):
            atomic_write(path, lambda tmp: tmp.write_text("".join(kept)))

    # ---- the loop ----------------------------------------------------------------------------
    def _loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        occ = batch["occ"].to(self.ctx.device, non_blocking=True).long()
        with autocast(self.ctx.device, self.cfg.precision):
            if self.cfg.stage == "tokenizer":
                out = self.train_module(occ)
                logs = {**out.losses, **out.stats}
            else:
                rel_poses = ego_steps(batch, self.module.pose_dims).to(self.ctx.device)
                commands = batch["commands"].to(self.ctx.device)
                out = self.train_module(occ, rel_poses, commands)
                logs = out.losses
        return out.loss, {k: float(v.detach()) if torch.is_tensor(v) else float(v) for k, v in logs.items()}

    @contextmanager
    def _signals(self) -> Iterator[None]:
        def stop(signum: int, _frame: object) -> None:
            self._stop = True
            if self.ctx.main:
                logger.warning("signal %d: saving a checkpoint after this step, then stopping", signum)

        previous = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def _state(self) -> dict[str, Any]:
        return {
            "epoch": self.epoch,
            "position": self.position,
            "scheduler": self.scheduler.state_dict(),
            "scaler": None if self.scaler is None else self.scaler.state_dict(),
            "config": self.cfg.to_dict(),
            "model_config": self.model_config,
        }

    def save(self) -> Path | None:
        """Write a checkpoint of the current step (rank 0); return its folder."""
        if not self.ctx.main:
            return None
        ema = None if self.ema is None else self.ema.module
        return save_checkpoint(
            self.checkpoints,
            self.step,
            self.module,
            self.optimizer,
            self._state(),
            ema=ema,
            keep=self.cfg.keep_checkpoints,
        )

    def fit(self) -> TrainSummary:
        """Train to ``max_steps`` (or the schedule's end), checkpointing, then export ``<out>/final``;
        the run folder is free for another writer afterwards."""
        try:
            return self._fit()
        finally:
            if self._lock is not None:
                self._lock.release()

    def _fit(self) -> TrainSummary:
        cfg, ctx = self.cfg, self.ctx
        target = min(self.total_steps, cfg.max_steps or self.total_steps)
        bar = tqdm(total=target, initial=self.step, desc=f"train {cfg.stage}", unit="step", disable=not self.progress)
        log_path = self.out / "metrics.jsonl"
        self.out.mkdir(parents=True, exist_ok=True)
        if ctx.main:  # a run killed before its first checkpoint left lines of steps this one redoes
            self._truncate_metrics(self.step)
        writer = self._tensorboard()
        started, samples, window_loss = time.perf_counter(), 0, []
        last_loss: float | None = None
        checkpoint: Path | None = None
        validation: dict[str, float] = {}
        self.validated: tuple[EvaluationReport, int, float] | None = None  # the last validation, where and when
        with self._signals(), bar:  # the bar ends its line before any error is printed
            while self.step < target and not self._stop:
                self.windows.set_epoch(self.epoch)
                self.sampler.set_epoch(self.epoch, self.position)
                for batch in self.loader:
                    micro = self.position % cfg.grad_accum
                    sync = micro == cfg.grad_accum - 1
                    no_sync = getattr(self.train_module, "no_sync", None)
                    with no_sync() if (no_sync is not None and not sync) else nullcontext():
                        try:
                            loss, logs = self._loss(batch)
                            scaled = loss / cfg.grad_accum
                            (self.scaler.scale(scaled) if self.scaler else scaled).backward()
                        except (RuntimeError, torch.OutOfMemoryError) as error:
                            if _is_oom(error):
                                raise TrainingError(
                                    f"Out of memory at batch_size {cfg.batch_size} x {cfg.data.window} frames: "
                                    "lower --set batch_size=..., or keep the batch and raise grad_accum, or use "
                                    "--set precision=bf16."
                                ) from error
                            raise
                    if not math.isfinite(loss.item()):
                        raise TrainingError(
                            f"The loss became {loss.item()} at step {self.step}; lower optim.lr or check the data."
                        )
                    self.position += 1
                    samples += batch["occ"].shape[0] * ctx.world_size
                    window_loss.append(loss.item())
                    if not sync:
                        continue
                    grad_norm = self._optimizer_step()
                    bar.update()
                    self._stop = self._any_rank(self._stop)
                    if self.step % cfg.log_every == 0 or self.step == target:
                        rate = samples / max(time.perf_counter() - started, 1e-9)
                        record = {
                            "step": self.step,
                            "epoch": self.epoch,
                            **self._mean_over_ranks({"loss": float(np.mean(window_loss)), **logs}),
                            "lr": self.optimizer.param_groups[0]["lr"],
                            "grad_norm": grad_norm,
                            "samples_per_s": rate,
                            "elapsed_s": time.perf_counter() - started,
                        }
                        window_loss = []
                        if ctx.main:
                            with open(log_path, "a") as f:
                                f.write(json.dumps(record) + "\n")
                            if writer is not None:
                                for key, value in record.items():
                                    writer.add_scalar(key, value, self.step)
                            bar.set_postfix(loss=f"{record['loss']:.4f}", lr=f"{record['lr']:.2e}", sps=f"{rate:.2f}")
                        last_loss = record["loss"]
                    if self.step % cfg.checkpoint_every == 0:
                        checkpoint = self.save()
                    if self.step >= target or self._stop:
                        break
                else:
                    self.epoch, self.position = self.epoch + 1, 0
                    if self._validating and self.epoch % cfg.val_every == 0:
                        validation = self._validate(writer)
            # Reaching the last step ends the loop before the epoch's end above: the model a run exports
            # is validated whatever its schedule.
            if self._validating and not self._stop and (self.validated is None or self.validated[1] != self.step):
                validation = self._validate(writer)
        checkpoint = self.save() or checkpoint
        exported = None
        if ctx.main and not self._stop:
            exported = str(self._export())
        if ctx.world_size > 1:
            dist.barrier()  # the other ranks wait for rank 0's checkpoint and export
        seconds = time.perf_counter() - started
        return TrainSummary(
            cfg.stage,
            self.step,
            self.step / self.steps_per_epoch,
            seconds,
            samples / max(seconds, 1e-9),
            last_loss,
            None if checkpoint is None else str(checkpoint),
            exported,
            self._stop,
            validation,
            None if self.validated is None else self.validated[1:],
        )

    @property
    def _validating(self) -> bool:
        return bool(self.cfg.val_every and self.cfg.data.val_root)

    def _any_rank(self, flag: bool) -> bool:
        """True on every process when it is on one: a signal reaching one rank stops them all at the same step."""
        if self.ctx.world_size == 1:
            return flag
        value = torch.tensor([float(flag)], device=self.ctx.device)
        dist.all_reduce(value, op=dist.ReduceOp.MAX)
        return bool(value.item())

    def _mean_over_ranks(self, logs: dict[str, float]) -> dict[str, float]:
        """The logged losses and codebook statistics averaged over the processes (each saw its own batches)."""
        if self.ctx.world_size == 1:
            return logs
        values = torch.tensor(list(logs.values()), dtype=torch.float64, device=self.ctx.device)
        dist.all_reduce(values)
        return dict(zip(logs, (values / self.ctx.world_size).tolist()))

    def _optimizer_step(self) -> float:
        cfg = self.cfg
        if self.scaler is not None:
            self.scaler.unscale_(self.optimizer)
        params = [p for p in self.module.parameters() if p.requires_grad]
        grad_norm = float(
            torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip if cfg.optim.grad_clip > 0 else float("inf"))
        )
        if self.scaler is not None:
            self.scaler.step(self.optimizer)
            self.scaler.update()
        else:
            self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        # OccWorld's train.py order: step_update(global_iter), then global_iter += 1, so step k runs
        # at lr(k - 1) (step 0 at the warmup's start).
        self.scheduler.step_update(self.step)
        self.step += 1
        if self.ema is not None:
            self.ema.update(self.module, step=self.step)
        return grad_norm

    def _tensorboard(self) -> Any:
        if not self.ctx.main:
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is optional
            return None
        return SummaryWriter(str(self.out / "tensorboard"))

    def _validate(self, writer: Any) -> dict[str, float]:
        """Score the model on ``data.val_root``; logged with its step and epoch, and kept for the card."""
        from ..evaluation import evaluate_forecasting, evaluate_reconstruction

        if not self.ctx.main:
            return {}
        data = self.cfg.data
        module = self.ema.module if self.ema is not None else self.module
        if self.cfg.stage == "tokenizer":
            windows = OccupancyWindows(data.val_root, 1, mode="sequential", next_frame=False)
            report = evaluate_reconstruction(module, windows, limit=data.val_limit, progress=False)
            result = {"recon_iou": report.reconstruction.iou[0], "recon_miou": report.reconstruction.miou[0]}
        else:
            windows = OccupancyWindows(data.val_root, 11, mode="sequential")
            report = evaluate_forecasting(module, windows, limit=data.val_limit, progress=False)
            row = report.forecast_row()
            result = {
                "miou_mean": row.get("miou_mean", float("nan")),
                "iou_mean": row.get("iou_mean", float("nan")),
                "l2_at_mean": report.planning["l2_at_mean"],
            }
        module.train()  # a world model keeps its tokenizer in eval mode
        epoch = self.step / self.steps_per_epoch
        self.validated = (report, self.step, epoch)
        with open(self.out / "metrics.jsonl", "a") as f:
            f.write(
                json.dumps({"step": self.step, "epoch": epoch, **{f"val_{k}": v for k, v in result.items()}}) + "\n"
            )
        if writer is not None:
            for key, value in result.items():
                writer.add_scalar(f"val/{key}", value, self.step)
        return result

    def _export(self) -> Path:
        """The trained model (EMA weights when kept) in the pretrained format, at ``<out>/final``, with a
        card naming what it is, what it was trained on and its last validation (at which step)."""
        module = self.ema.module if self.ema is not None else self.module
        trained_on = dataset_of(self.cfg.data.root)
        preset = self.model_config.get("preset") or self.model_config["type"]
        if self.cfg.stage == "tokenizer":
            part = self.model_config["tokenizer"]["type"]
            name, title = (
                f"{part}.{trained_on['name']}",
                f"{part} tokenizer of {preset}, trained on {trained_on['name']}",
            )
        else:
            name, title = f"{preset}.{trained_on['name']}", f"{preset} world model, trained on {trained_on['name']}"
        epochs = self.step / self.steps_per_epoch
        results = []
        if self.validated is not None:
            report, step, epoch = self.validated
            results = report.card_results(dataset_of(self.cfg.data.val_root), {"step": step, "epoch": round(epoch, 2)})
        card = {
            "name": name,
            "title": title,
            "description": (
                f"Trained by occworlds {__version__}: {self.step} optimizer steps ({epochs:.2f} epochs) of the "
                f"{self.cfg.stage} stage."
            ),
            "training_data": f"{' '.join(v for k, v in trained_on.items() if k != 'version')} ({self.cfg.data.root})",
            "datasets": [trained_on["name"]],
            "training": {
                "stage": self.cfg.stage,
                "steps": self.step,
                "epochs": round(epochs, 2),
                "recipe": self.cfg.to_dict(),
                **({"recipe_changed_on_resume": self.recipe_changes} if self.recipe_changes else {}),
                "ema": self.ema is not None,
            },
            "results": results,
            "limitations": limitations(
                " ".join(v for k, v in trained_on.items() if k != "version"),
                f"{sum(p.numel() for p in module.parameters()) / 1e6:.1f} M parameters and {self.step} steps",
            ),
        }
        try:
            return save_pretrained(module, self.out / "final", card=card, overwrite_card=True)
        except CheckpointError as error:  # pragma: no cover - a save error is already explicit
            raise TrainingError(str(error)) from error
