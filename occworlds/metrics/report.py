"""Evaluation results in the papers' table layout (Markdown) and as JSON."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..contract import OCC3D_CLASS_NAMES
from .occupancy import OccupancyScores
from .planning import HORIZONS, PlanningScores

__all__ = ["PLANNING_CONVENTIONS", "EvaluationReport"]

# Future steps at 2 Hz that the 1 s / 2 s / 3 s columns read: indices 1, 3, 5 (OccWorld eval_metric_stp3.py).
STEP_OF_SECOND = {1: 1, 2: 3, 3: 5}
# The planning metrics in both conventions: key prefix, label, scale to the unit shown.
PLANNING_CONVENTIONS = (
    ("l2_at", "L2 at t (m), UniAD", 1.0),
    ("l2_avg", "L2 averaged to t (m), ST-P3", 1.0),
    ("collision_at", "Collision at t (%), UniAD", 100.0),
    ("collision_avg", "Collision averaged to t (%), ST-P3", 100.0),
)

TARGET_NAMES = {"occworld": "occworld (OccWorld's unrotated sum of steps)", "exact": "exact (the composed poses)"}


@dataclass
class EvaluationReport:
    """What an evaluation measured; any part may be absent."""

    name: str = "model"
    forecasting: OccupancyScores | None = None  # per future step (0.5 s apart)
    reconstruction: OccupancyScores | None = None  # one pooled step
    planning: PlanningScores | None = None
    fps: float | None = None  # future frames per second of wall time (see occworlds.metrics.timing)
    memory_mb: float | None = None
    notes: dict[str, Any] = field(default_factory=dict)  # samples, device, protocol options
    references: list[EvaluationReport] = field(default_factory=list)  # rows to read this one against

    # ---- tables -----------------------------------------------------------------------------
    def forecast_row(self) -> dict[str, float]:
        """mIoU / IoU at 1, 2, 3 s and their mean, in percent."""
        row: dict[str, float] = {}
        if self.forecasting is None:
            return row
        for metric in ("miou", "iou"):
            values = getattr(self.forecasting, metric)
            picked = [values[STEP_OF_SECOND[s]] for s in HORIZONS if STEP_OF_SECOND[s] < len(values)]
            for s, v in zip(HORIZONS, picked):
                row[f"{metric}_{s}s"] = v
            if len(picked) == len(HORIZONS):
                row[f"{metric}_mean"] = sum(picked) / len(picked)
        return row

    def to_markdown(self) -> str:
        """The forecasting-and-planning table (CascadeOcc's Table 2 layout) with the reference rows under
        this one, the planning metrics in both conventions, and the reconstruction table with per-class
        IoU, as available."""
        lines = []
        if self.forecasting is not None or self.planning is not None:
            head = ["Method", "mIoU 1s", "2s", "3s", "Avg.", "IoU 1s", "2s", "3s", "Avg."]
            head += ["L2 1s", "2s", "3s", "Avg.", "Col. 1s", "2s", "3s", "Avg.", "FPS", "Memory (MB)"]
            lines += [_row(head), _row(["---"] + ["---:"] * (len(head) - 1))]
            lines += [_row(report._table_cells()) for report in (self, *self.references)]
            lines += ["", self.protocol(), ""]
            lines += self._present_classes_table()
        if self.planning is not None:
            target = self.notes.get("planning_target", "occworld")
            lines += [f"| Planning (target: {target}) | 1s | 2s | 3s | Avg. |", "|---|---:|---:|---:|---:|"]
            for key, label, scale in PLANNING_CONVENTIONS:
                cells = [_fmt(self._plan(f"{key}_{s}s"), scale) for s in HORIZONS] + [
                    _fmt(self._plan(f"{key}_mean"), scale)
                ]
                lines.append(_row([label, *cells]))
            lines.append("")
        if self.reconstruction is not None:
            names = [n for i, n in enumerate(OCC3D_CLASS_NAMES) if i != 17]
            lines += [_row(["Method", "IoU", "mIoU", *names]), _row(["---"] + ["---:"] * (len(names) + 2))]
            rec = self.reconstruction
            lines += [_row([self.name, _fmt(rec.iou[0]), _fmt(rec.miou[0]), *[_fmt(v) for v in rec.per_class[0]]]), ""]
            if rec.absent and rec.absent[0]:
                lines += [
                    f"{rec.absent[0]} of {len(names)} classes have no voxel in the ground truth and score 100 by "
                    f"OccWorld's rule; mIoU over the present classes: {_fmt(rec.miou_present[0])}.",
                    "",
                ]
        return "\n".join(lines)

    def _present_classes_table(self) -> list[str]:
        """Where classes are absent from the ground truth (OccWorld scores each 100), how many, and every
        row's mIoU over the present classes beside it."""
        scores = self.forecasting
        steps = [STEP_OF_SECOND[s] for s in HORIZONS]
        if scores is None or not scores.absent or not any(scores.absent[t] for t in steps if t < len(scores.absent)):
            return []
        absent = " / ".join(str(scores.absent[t]) for t in steps if t < len(scores.absent))
        lines = [
            f"Classes without a voxel in the ground truth at 1 / 2 / 3 s: {absent} of {len(scores.per_class[0])}; "
            "OccWorld's mIoU above scores each 100. Over the present classes only:",
            "",
            _row(["Method", "mIoU (present) 1s", "2s", "3s", "Avg."]),
            _row(["---", "---:", "---:", "---:", "---:"]),
        ]
        for report in (self, *self.references):
            values = report.forecasting.miou_present if report.forecasting is not None else []
            picked = [values[t] for t in steps if t < len(values)]
            mean = sum(picked) / len(picked) if len(picked) == len(steps) else None
            lines.append(_row([report.name, *[_fmt(v) for v in picked], _fmt(mean)]))
        return [*lines, ""]

    def _table_cells(self) -> list[str]:
        """This report's row of the forecasting-and-planning table."""
        row = self.forecast_row()
        cells = [self.name]
        for metric in ("miou", "iou"):
            cells += [_fmt(row.get(f"{metric}_{s}s")) for s in HORIZONS] + [_fmt(row.get(f"{metric}_mean"))]
        for metric, scale in (("l2_at", 1.0), ("collision_at", 100.0)):
            cells += [_fmt(self._plan(f"{metric}_{s}s"), scale) for s in HORIZONS]
            cells.append(_fmt(self._plan(f"{metric}_mean"), scale))
        return [*cells, _fmt(self.fps), _fmt(self.memory_mb, digits=0)]

    def protocol(self) -> str:
        """The windows, the frames observed, what was scored and the planning target, in one line."""
        notes = self.notes
        planned = notes.get("planning", True)
        if notes.get("occworld_windows"):
            rule = "OccWorld's traverse"
        else:
            rule = "every window with its next frame" if planned else "every window, to each scene's last frame"
        scenes = f" from {notes['scenes']} scenes" if "scenes" in notes else ""
        frames = f" of {notes['history']} observed + {notes['steps']} forecast frames" if "history" in notes else ""
        line = f"Windows: {notes.get('windows', '?')}{scenes}{frames} ({rule})"
        if notes.get("mask", "none") != "none":
            line += f"; scored inside mask_{notes['mask']}"
        if planned:
            target = notes.get("planning_target", "occworld")
            line += f"; planning target: {TARGET_NAMES.get(target, target)}."
        else:
            line += "; planning not scored: no scene holds the frame after a window, which its target needs."
        if notes.get("trajectory") == "ground_truth":
            line += " GT trajectory: the model was fed the true future ego steps (not comparable with planned rows)."
        dropped = notes.get("dropped_scenes") or {}
        if dropped:
            listed = ", ".join(f"{name} ({why})" for name, why in list(dropped.items())[:5])
            line += f" Left out {len(dropped)} scene(s) without a window: {listed}{' ...' if len(dropped) > 5 else ''}."
        return line

    def _plan(self, key: str) -> float | None:
        return None if self.planning is None else self.planning.values.get(key)

    # ---- JSON -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "forecasting": None if self.forecasting is None else {**asdict(self.forecasting), **self.forecast_row()},
            "reconstruction": None if self.reconstruction is None else asdict(self.reconstruction),
            "planning": None if self.planning is None else {**self.planning.values, "samples": self.planning.samples},
            "fps": self.fps,
            "memory_mb": self.memory_mb,
            "notes": self.notes,
            "references": [r.to_dict() for r in self.references],
        }

    def save(self, path: str | Path) -> Path:
        """Write the report as JSON (and the tables as Markdown next to it, ``.md``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2))
        path.with_suffix(".md").write_text(self.to_markdown() + "\n")
        return path


def _fmt(value: float | None, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if value is None else f"{value * scale:.{digits}f}"


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"
