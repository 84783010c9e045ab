"""One training engine for both stages: the tokenizer (reconstruction), then the world model.

OccWorld trains its VQ-VAE first and then the world model with the tokenizer frozen (:mod:`.stage2`).
Everything the field's repos make hard is handled here: one CPU, one GPU or a torchrun cluster
(DistributedDataParallel), bf16 / fp16, gradient accumulation, an EMA of the weights, exact resume
from atomic checkpoints, and a clean stop on SIGTERM / SIGINT. The parts: the run folder
(:mod:`.run_folder`), the data (:mod:`.loader`), the optimisation (:mod:`.optimization`), validation and
export (:mod:`.export`).
"""

from __future__ import annotations

import logging
import math
import random
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from timm.utils import ModelEmaV3
from torch.nn.parallel import DistributedDataParallel
from tqdm.auto import tqdm

from ..config import build
from ..data import data_occupancy
from ..ego import ego_steps
from ..layers import set_activation_checkpointing
from ..metrics import EvaluationReport
from ..models import WorldModel, build_model
from ..models.factory import resolve_model_config
from ..precision import autocast, check_precision
from ..tokenizers import Tokenizer
from .agent_fit import fit_agent_forecaster
from .config import TrainConfig, flat_recipe
from .distributed import setup_distributed
from .errors import TrainingError
from .export import TrainSummary, export, validate
from .loader import make_loader
from .logs import Record
from .optimization import make_optimization
from .run_folder import RunFolder, RunLockedError
from .stage2 import load_trained_tokenizer
from .token_cache import TokenCache

__all__ = ["TrainSummary", "Trainer", "TrainingError"]

logger = logging.getLogger(__name__)


# Recipe fields a resumed run may change: they do not alter what is trained.
RESUMABLE_CHANGES = frozenset(
    {
        "max_steps",
        "log_every",
        "checkpoint_every",
        "keep_checkpoints",
        "val_every",
        "out",
        "activation_checkpointing",
        "token_cache_gib",
        "trackers",
        "mlflow_uri",
    }
    | {"data.workers", "data.cache", "data.val_root", "data.val_limit"}
)


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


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
    holder (:class:`~.run_folder.RunFolder`) until this one finishes :meth:`fit`.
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
        check_precision(self.ctx.device, config.precision)  # before any work: emulated bf16 is a trap
        self.model_config = resolve_model_config(config.model)
        learns_flow = config.stage == "world-model" and self.model_config.get("flow_head", False)
        self.windows, self.sampler, self.loader = make_loader(config, self.ctx, ("flow",) if learns_flow else ())
        self._build_module(tokenizer)
        self.steps_per_epoch = self.sampler.batches_per_epoch // config.grad_accum
        if self.steps_per_epoch == 0:
            raise TrainingError(
                f"grad_accum {config.grad_accum} exceeds the {self.sampler.batches_per_epoch} batches of an epoch."
            )
        self.total_steps = min(self.steps_per_epoch * config.epochs, config.max_steps or math.inf)
        self.optimization = make_optimization(self.module, config, self.steps_per_epoch * config.epochs)
        self.ema = ModelEmaV3(self.module, decay=config.ema_decay) if config.ema_decay else None
        self.train_module: torch.nn.Module = self.module
        if self.ctx.world_size > 1:
            ids = [self.ctx.local_rank] if self.ctx.device.type == "cuda" else None
            self.train_module = DistributedDataParallel(self.module, device_ids=ids)
        if config.compile:
            # Static shapes: the first step's k-means seeding changes a guard, and the dynamic-shape graph
            # dynamo then tries fails in inductor on the tokenizer (torch 2.14, CPU).
            self.train_module = torch.compile(self.train_module, dynamic=False)

        self.step, self.epoch, self.position = 0, 0, 0  # optimizer steps; epoch; micro-batches into the epoch
        self.resumed_from: Path | None = None
        try:  # from here on this run writes into its folder: alone
            self.folder = RunFolder(self.out, main=self.ctx.main)
        except RunLockedError as error:
            raise TrainingError(str(error)) from None
        try:
            if resume:
                self._resume()
            if self.step == 0:  # a resumed run has its fitted agent forecaster in the checkpoint
                self._fit_agent_forecaster()
        except BaseException:
            self.folder.release()
            raise
        self._stop, self.stop_signal = False, None  # the signal that stopped the run, if one did

    # ---- set-up ------------------------------------------------------------------------------
    @property
    def tokenizer(self) -> Tokenizer:
        """The tokenizer being trained (stage 1) or the frozen one the world model uses (stage 2)."""
        return self.module.tokenizer if isinstance(self.module, WorldModel) else self.module

    def _build_module(self, tokenizer: str | Path | None) -> None:
        """The module this stage trains, on the data's occupancy: the tokenizer alone (as its own config builds
        it: an EMA codebook takes no gradient), or the world model over the trained `tokenizer`."""
        cfg = self.cfg
        if cfg.stage == "world-model":
            self.module: torch.nn.Module = build_model(self.model_config)
            self.windows.index.require_poses("training a world model")
        else:
            self.module = build("tokenizer", self.model_config["tokenizer"])
        data_grid, model_grid = tuple(self.windows.index.grid_size), tuple(self.tokenizer.grid_size)
        if data_grid != model_grid:
            raise TrainingError(
                f"The data at {cfg.data.root} has a {data_grid} grid but the model expects {model_grid}: "
                f"set model.tokenizer.grid_size={list(data_grid)} or use a dataset of the model's grid."
            )
        try:  # what the tokenizer learns is this data's occupancy; its checkpoints record it
            self.tokenizer.occupancy = data_occupancy(self.windows.index)
        except ValueError as error:
            raise TrainingError(f"The data at {cfg.data.root} does not fit the model: {error}") from None
        self.token_cache: TokenCache | None = None
        if cfg.stage == "world-model":
            loaded = load_trained_tokenizer(self.module, tokenizer, cfg.data.root)
            self.model_config = {**self.model_config, "tokenizer": loaded}
            if cfg.token_cache_gib:
                frames = sum(len(scene) for scene in self.windows.index.scenes)
                self.token_cache = TokenCache(self.module.tokenizer, frames, cfg.token_cache_gib)
        self.module.to(self.ctx.device).train()
        set_activation_checkpointing(self.module, cfg.activation_checkpointing)

    def _fit_agent_forecaster(self) -> None:
        """Fit a world model's agent forecaster on the training split's boxes before stage 2, which leaves
        it frozen (occworlds.train.agent_fit)."""
        forecaster = getattr(self.module, "agent_forecaster", None)
        if forecaster is None:
            return
        cfg = self.cfg
        first, last = fit_agent_forecaster(
            forecaster, self.windows.index, steps=cfg.agent_steps, frames=cfg.data.window, seed=cfg.seed
        )
        if self.ema is not None:  # the average starts from the fitted forecaster and keeps it
            self.ema.module.agent_forecaster.load_state_dict(forecaster.state_dict())
        logger.info("agent forecaster fitted on the boxes in %d steps: loss %.3f -> %.3f", cfg.agent_steps, first, last)

    def _resume(self) -> None:
        ema = None if self.ema is None else self.ema.module
        found = self.folder.resume(self.module, self.optimization.optimizer, ema)
        if found is None:
            logger.info("no checkpoint in %s: starting from scratch", self.folder.checkpoints)
            return
        checkpoint, state = found
        self._check_recipe(state.get("config", {}), checkpoint)
        self.step, self.epoch, self.position = state["step"], state["epoch"], state["position"]
        self.folder.truncate_log(self.step)
        self.optimization.scheduler.load_state_dict(state["scheduler"])
        if self.optimization.scaler is not None and state.get("scaler"):
            self.optimization.scaler.load_state_dict(state["scaler"])
        self.resumed_from = checkpoint
        if self.ctx.main:
            logger.info("resumed from %s (step %d, epoch %d)", checkpoint, self.step, self.epoch)

    def _check_recipe(self, saved: dict[str, Any], checkpoint: Path) -> None:
        """Refuse to resume under a recipe that trains differently from the checkpoint's (or record the
        change, with allow_recipe_change): the card must describe what was trained."""
        before, after = flat_recipe(saved), flat_recipe(self.cfg.to_dict())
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
                cache = self.token_cache
                quantized = None if cache is None else cache.quantize(occ, batch["scene"], batch["start"])
                flow = batch["flow"].to(self.ctx.device, non_blocking=True) if "flow" in batch else None
                out = self.train_module(occ, rel_poses, commands, quantized=quantized, flow=flow)
                logs = out.losses
        return out.loss, {k: float(v.detach()) if torch.is_tensor(v) else float(v) for k, v in logs.items()}

    @contextmanager
    def _signals(self) -> Iterator[None]:
        def stop(signum: int, _frame: object) -> None:
            self._stop, self.stop_signal = True, signum
            if self.ctx.main:
                logger.warning("signal %d: saving a checkpoint after this step, then stopping", signum)

        previous = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def _state(self) -> dict[str, Any]:
        scaler = self.optimization.scaler
        return {
            "epoch": self.epoch,
            "position": self.position,
            "scheduler": self.optimization.scheduler.state_dict(),
            "scaler": None if scaler is None else scaler.state_dict(),
            "config": self.cfg.to_dict(),
            "model_config": self.model_config,
        }

    def save(self) -> Path | None:
        """Write a checkpoint of the current step (rank 0); return its folder."""
        ema = None if self.ema is None else self.ema.module
        return self.folder.save(
            self.step, self.module, self.optimization.optimizer, self._state(), ema=ema, keep=self.cfg.keep_checkpoints
        )

    def fit(self) -> TrainSummary:
        """Train to ``max_steps`` (or the schedule's end), checkpointing, then export ``<out>/final``;
        the run folder is free for another writer afterwards."""
        try:
            return self._fit()
        finally:
            self.folder.release()

    def _fit(self) -> TrainSummary:
        started, self.samples, self.window_loss, self.last_loss = time.perf_counter(), 0, [], None
        self.validated: tuple[EvaluationReport, int, float] | None = None  # the last validation, where and when
        self.validation: dict[str, float] = {}
        self.folder.truncate_log(self.step)  # a run killed before its first checkpoint logged steps it redoes
        self.started = started
        self.folder.open_trackers(self.cfg.trackers, self.cfg.to_dict(), self.cfg.mlflow_uri)
        bar = tqdm(total=self.total_steps, initial=self.step, desc=f"train {self.cfg.stage}", unit="step")
        bar.disable = not self.progress
        checkpoint = None
        with self._signals(), bar:  # the bar ends its line before any error is printed
            while self.step < self.total_steps and not self._stop:
                checkpoint = self._epoch(bar) or checkpoint
            # Reaching the last step ends the loop before the epoch's end: the model a run exports is
            # validated whatever its schedule.
            if self._validating and not self._stop and (self.validated is None or self.validated[1] != self.step):
                self._validate()
        checkpoint = self.save() or checkpoint
        exported = None
        if self.ctx.main and not self._stop:
            exported = str(self._export())
        if self.ctx.world_size > 1:
            dist.barrier()  # the other ranks wait for rank 0's checkpoint and export
        seconds = time.perf_counter() - started
        return TrainSummary(
            self.cfg.stage,
            self.step,
            self.step / self.steps_per_epoch,
            seconds,
            self.samples / max(seconds, 1e-9),
            self.last_loss,
            None if checkpoint is None else str(checkpoint),
            exported,
            self._stop,
            self.validation,
            None if self.validated is None else self.validated[1:],
        )

    def _epoch(self, bar: tqdm) -> Path | None:
        """The rest of the current epoch, to its end or the last step; the last checkpoint written."""
        cfg, checkpoint = self.cfg, None
        self.windows.set_epoch(self.epoch)
        self.sampler.set_epoch(self.epoch, self.position)
        for batch in self.loader:
            sync = self.position % cfg.grad_accum == cfg.grad_accum - 1
            loss, logs = self._backward(batch, sync)
            self.position += 1
            self.samples += batch["occ"].shape[0] * self.ctx.world_size
            self.window_loss.append(loss)
            if not sync:
                continue
            grad_norm = self._optimizer_step()
            bar.update()
            self._stop = self._any_rank(self._stop)
            if self.step % cfg.log_every == 0 or self.step == self.total_steps:
                self._log(logs, grad_norm, bar)
            if self.step % cfg.checkpoint_every == 0:
                checkpoint = self.save()
            if self.step >= self.total_steps or self._stop:
                return checkpoint
        self.epoch, self.position = self.epoch + 1, 0
        if self._validating and self.epoch % cfg.val_every == 0:
            self._validate()
        return checkpoint

    def _backward(self, batch: dict[str, Any], sync: bool) -> tuple[float, dict[str, float]]:
        """The loss of one micro-batch and its logged terms, its gradients accumulated (synchronised across
        ranks when `sync`)."""
        cfg = self.cfg
        no_sync = getattr(self.train_module, "no_sync", None)
        with no_sync() if (no_sync is not None and not sync) else nullcontext():
            try:
                loss, logs = self._loss(batch)
                self.optimization.backward(loss / cfg.grad_accum)
            except (RuntimeError, torch.OutOfMemoryError) as error:
                if _is_oom(error):
                    raise TrainingError(
                        f"Out of memory at batch_size {cfg.batch_size} x {cfg.data.window} frames: lower --set "
                        "batch_size=..., or keep the batch and raise grad_accum, or use --set precision=bf16."
                    ) from error
                raise
        value = loss.item()  # one device sync per micro-batch
        if not math.isfinite(value):
            raise TrainingError(f"The loss became {value} at step {self.step}; lower optim.lr or check the data.")
        return value, logs

    def _log(self, logs: dict[str, float], grad_norm: float, bar: tqdm) -> None:
        elapsed = time.perf_counter() - self.started
        rate = self.samples / max(elapsed, 1e-9)
        values = {
            **self._mean_over_ranks({"loss": float(np.mean(self.window_loss)), **logs}),
            "lr": self.optimization.lr,
            "grad_norm": grad_norm,
            "samples_per_s": rate,
        }
        self.window_loss = []
        self.folder.log(Record("train", self.step, self.step / self.steps_per_epoch, elapsed, values))
        bar.set_postfix(loss=f"{values['loss']:.4f}", lr=f"{values['lr']:.2e}", sps=f"{rate:.2f}")
        self.last_loss = values["loss"]

    def _optimizer_step(self) -> float:
        grad_norm = self.optimization.step(self.step)
        self.step += 1
        if self.ema is not None:
            self.ema.update(self.module, step=self.step)
        return grad_norm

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

    def _validate(self) -> None:
        """Score the model on ``data.val_root``; logged with its step and epoch, and kept for the card."""
        if not self.ctx.main:
            return
        report, self.validation = validate(self.ema.module if self.ema is not None else self.module, self.cfg)
        epoch = self.step / self.steps_per_epoch
        self.validated = (report, self.step, epoch)
        self.folder.log(Record("val", self.step, epoch, time.perf_counter() - self.started, dict(self.validation)))

    def _export(self) -> Path:
        """The trained model (EMA weights when kept) at ``<out>/final``, with its card."""
        epochs = self.step / self.steps_per_epoch
        training = {
            "stage": self.cfg.stage,
            "steps": self.step,
            "epochs": round(epochs, 2),
            "recipe": self.cfg.to_dict(),
            **({"recipe_changed_on_resume": self.recipe_changes} if self.recipe_changes else {}),
            "ema": self.ema is not None,
        }
        module = self.ema.module if self.ema is not None else self.module
        return export(module, self.out / "final", self.cfg, self.model_config, training, self.validated)
