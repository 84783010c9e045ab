"""What a run reports: its summary, validation on held-out scenes, and the exported model with its card
(what it is, what it was trained on, at which step each figure was measured)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from .._version import __version__
from ..cards import limitations
from ..data import OccupancyWindows, dataset_of
from ..hub import CheckpointError
from ..metrics import EvaluationReport
from ..models import save_pretrained
from .config import TrainConfig
from .errors import TrainingError

__all__ = ["TrainSummary", "export", "validate"]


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


def validate(module: torch.nn.Module, cfg: TrainConfig) -> tuple[EvaluationReport, dict[str, float]]:
    """Score `module` on ``data.val_root`` (``data.val_limit`` windows): its report and the figures logged."""
    from ..evaluation import evaluate_forecasting, evaluate_reconstruction

    data = cfg.data
    if cfg.stage == "tokenizer":
        windows = OccupancyWindows(data.val_root, 1, mode="sequential", next_frame=False)
        report = evaluate_reconstruction(module, windows, limit=data.val_limit, progress=False)
        result = {"recon_iou": report.reconstruction.iou[0], "recon_miou": report.reconstruction.miou[0]}
    else:
        windows = OccupancyWindows(data.val_root, 11, mode="sequential")  # OccWorld's: 5 observed, 6 forecast
        report = evaluate_forecasting(module, windows, limit=data.val_limit, progress=False)
        row = report.forecast_row()
        result = {
            "miou_mean": row.get("miou_mean", float("nan")),
            "iou_mean": row.get("iou_mean", float("nan")),
            "l2_at_mean": report.planning["l2_at_mean"],
        }
    module.train()  # a world model keeps its tokenizer in eval mode
    return report, result


def export(
    module: torch.nn.Module,
    out: Path,
    cfg: TrainConfig,
    model_config: dict[str, Any],
    training: dict[str, Any],
    validated: tuple[EvaluationReport, int, float] | None,
) -> Path:
    """Save `module` in the pretrained format at `out` with its card: `training` (stage, steps, epochs,
    ...) and the `validated` report with its (step, epoch)."""
    trained_on = dataset_of(cfg.data.root)
    data_name = " ".join(v for k, v in trained_on.items() if k != "version")
    preset = model_config.get("preset") or model_config["type"]
    if cfg.stage == "tokenizer":
        part = model_config["tokenizer"]["type"]
        name, title = f"{part}.{trained_on['name']}", f"{part} tokenizer of {preset}, trained on {trained_on['name']}"
    else:
        name, title = f"{preset}.{trained_on['name']}", f"{preset} world model, trained on {trained_on['name']}"
    results = []
    if validated is not None:
        report, step, epoch = validated
        results = report.card_results(dataset_of(cfg.data.val_root), {"step": step, "epoch": round(epoch, 2)})
    steps, epochs = training["steps"], training["epochs"]
    card = {
        "name": name,
        "title": title,
        "description": (
            f"Trained by occworlds {__version__}: {steps} optimizer steps ({epochs:.2f} epochs) of the "
            f"{cfg.stage} stage."
        ),
        "training_data": f"{data_name} ({cfg.data.root})",
        "datasets": [trained_on["name"]],
        "training": training,
        "results": results,
        "limitations": limitations(
            data_name, f"{sum(p.numel() for p in module.parameters()) / 1e6:.1f} M parameters and {steps} steps"
        ),
    }
    try:
        return save_pretrained(module, out, card=card, overwrite_card=True)
    except CheckpointError as error:  # pragma: no cover - a save error is already explicit
        raise TrainingError(str(error)) from error
