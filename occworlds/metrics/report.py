"""Evaluation results in the papers' table layout (Markdown) and as JSON, each figure with its 95 %
interval and each model row's paired differences from the rows it is read against."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._io import json_text
from ..cards import TASKS
from ..contract import OCC3D_CLASS_NAMES
from .intervals import FEW_SCENES, Bootstrap, Difference, Figures
from .occupancy import OccupancyScores
from .planning import HORIZONS, PlanningScores
from .statistics import FORECAST_METRICS, STEP_OF_SECOND, SceneStatistics, horizon_figures

__all__ = ["PLANNING_CONVENTIONS", "EvaluationReport"]

# The planning metrics in both conventions: key prefix, label, scale to the unit shown.
PLANNING_CONVENTIONS = (
    ("l2_at", "L2 at t (m), UniAD", 1.0),
    ("l2_avg", "L2 averaged to t (m), ST-P3", 1.0),
    ("collision_at", "Collision at t (%), UniAD", 100.0),
    ("collision_avg", "Collision averaged to t (%), ST-P3", 100.0),
)
COLUMNS = [f"{s}s" for s in HORIZONS] + ["mean"]  # the 1s / 2s / 3s / Avg. cells of each metric
LABELS = {
    "miou": "mIoU",
    "miou_present": "mIoU (present)",
    "iou": "IoU",
    "movable_miou": "mIoU (movable)",
    "movable_iou": "IoU (movable)",
    "l2_at": "L2",
    "collision_at": "Col.",
}
SCALES = {"collision_at": 100.0}  # fractions shown as percentages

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
    statistics: SceneStatistics | None = None  # per scene, for the intervals

    # ---- figures ----------------------------------------------------------------------------
    def forecast_row(self) -> dict[str, float]:
        """mIoU, mIoU over the present classes, IoU and the movable classes' mIoU and IoU at 1, 2, 3 s and
        their mean, in percent (the movable ones absent from reports saved before them)."""
        if self.forecasting is None:
            return {}
        scores = {k: np.asarray(getattr(self.forecasting, k), np.float64) for k in FORECAST_METRICS}
        return {k: float(v) for k, v in horizon_figures(scores).items()}

    def _bootstrap(self) -> Bootstrap | None:
        """Resamples of this report's scenes; None with fewer than two (nothing to resample)."""
        if self.statistics is None or len(self.statistics.scenes) < 2:
            return None
        return Bootstrap(len(self.statistics.scenes))

    def _figures(self) -> Figures:
        assert self.statistics is not None
        return self.statistics.figures(reconstruction=self.reconstruction is not None)

    def intervals(self) -> dict[str, tuple[float, float]]:
        """The 95 % interval of every figure, from a bootstrap over scenes; {} without two scenes."""
        boot = self._bootstrap()
        return {} if boot is None else boot.interval([self.statistics.flat()], self._figures())

    def differences(self, other: EvaluationReport) -> list[Difference]:
        """This row minus `other` (scored on the same scenes) on the headline figures, paired over scenes."""
        boot = self._bootstrap()
        if boot is None or other.statistics is None or other.statistics.scenes != self.statistics.scenes:
            return []
        miou = "miou_present" if any(self._absent_classes()) else "miou"
        names = [f"{m}_{c}" for m in (miou, "iou") for c in COLUMNS] + ["l2_at_mean", "collision_at_mean"]
        return boot.differences([self.statistics.flat()], [other.statistics.flat()], self._figures(), names)

    def _absent_classes(self) -> list[int]:
        """Classes without a ground-truth voxel at 1 / 2 / 3 s (forecasting) or in the frames."""
        if self.reconstruction is not None:
            return self.reconstruction.absent[:1]
        absent = self.forecasting.absent if self.forecasting is not None else []
        return [absent[STEP_OF_SECOND[s]] for s in HORIZONS if STEP_OF_SECOND[s] < len(absent)]

    # ---- tables -----------------------------------------------------------------------------
    def to_markdown(self) -> str:
        """The forecasting-and-planning table (CascadeOcc's Table 2 layout), the reference rows under this
        one, each row's 95 % intervals under it, the paired differences from the reference rows, the
        planning metrics in both conventions, and the reconstruction table with per-class IoU."""
        lines = []
        if self.forecasting is not None or self.planning is not None:
            lines += self._forecast_table()
        if self.planning is not None:
            target = self.notes.get("planning_target", "occworld")
            lines += [f"| Planning (target: {target}) | 1s | 2s | 3s | Avg. |", "|---|---:|---:|---:|---:|"]
            intervals = self.intervals()
            for key, label, scale in PLANNING_CONVENTIONS:
                lines.append(_row([label, *[_fmt(self._plan(f"{key}_{c}"), scale) for c in COLUMNS]]))
                if intervals:
                    lines.append(
                        _row(["(95 % interval)", *[_span(intervals.get(f"{key}_{c}"), scale) for c in COLUMNS]])
                    )
            lines.append("")
        if self.reconstruction is not None:
            lines += self._reconstruction_table()
        return "\n".join(lines)

    def _forecast_table(self) -> list[str]:
        absent = self._absent_classes()
        movable = [m for m in ("movable_miou", "movable_iou") if self.forecasting and getattr(self.forecasting, m)]
        metrics = ["miou", *(["miou_present"] if any(absent) else []), "iou", *movable]
        head = ["Method"]
        for metric in [*metrics, "l2_at", "collision_at"]:
            head += [f"{LABELS[metric]} 1s", "2s", "3s", "Avg."]
        head += ["FPS", "Memory (MB)"]
        lines = [_row(head), _row(["---"] + ["---:"] * (len(head) - 1))]
        for report in (self, *self.references):
            lines += report._table_rows(metrics)
        lines += ["", self.protocol(), ""]
        lines += _paragraphs(self.reading_notes())
        lines += self.differences_table()
        return lines

    def _table_rows(self, metrics: list[str]) -> list[str]:
        """This report's row of the forecasting-and-planning table, and its row of intervals."""
        row, intervals = self.forecast_row(), self.intervals()
        cells, spans = [self.name], ["(95 % interval)"]
        for metric in [*metrics, "l2_at", "collision_at"]:
            scale = SCALES.get(metric, 1.0)
            for c in COLUMNS:
                key = f"{metric}_{c}"
                cells.append(_fmt(row.get(key) if metric in FORECAST_METRICS else self._plan(key), scale))
                spans.append(_span(intervals.get(key), scale))
        cells += [_fmt(self.fps), _fmt(self.memory_mb, digits=0)]
        return [_row(cells)] + ([_row([*spans, "", ""])] if intervals else [])

    def reading_notes(self) -> list[str]:
        """What to read and what not, one sentence or two each: how the intervals were made (and that too few
        scenes make them rough), and the classes absent from the ground truth with the figure to read instead."""
        absent = self._absent_classes()
        lines = []
        scenes = len(self.statistics.scenes) if self.statistics is not None else 0
        if scenes >= 2:
            line = (
                f"Intervals: 95 %, a bootstrap over the {scenes} scenes (windows of one scene move together; "
                "docs/evaluation.md)."
            )
            if scenes < FEW_SCENES:
                line += (
                    f" Only {scenes} scenes: a sample this small gives rough intervals, too narrow if anything "
                    "(a bootstrap cannot see scenes unlike these few); evaluate more scenes before trusting a "
                    "difference."
                )
            lines.append(line)
        elif self.statistics is not None:
            lines.append("One scene: no interval (a bootstrap resamples scenes); evaluate more scenes.")
        if any(absent):
            counts = " / ".join(map(str, absent))
            at = "at 1 / 2 / 3 s " if len(absent) > 1 else ""
            classes = len((self.forecasting or self.reconstruction).per_class[0])  # type: ignore[union-attr]
            lines.append(
                f"{counts} of {classes} classes have no voxel in the ground truth {at}and score 100 by OccWorld's "
                "rule, which lifts every row alike: read mIoU (present), the mean over the classes present."
            )
        return lines

    def comparisons(self) -> list[tuple[str, list[Difference]]]:
        """This row minus each reference row, paired over scenes (references without statistics left out)."""
        compared = [(r.name, self.differences(r)) for r in self.references]
        return [(name, d) for name, d in compared if d]

    def differences_sentence(self) -> str:
        """One line: against which rows, on how many figures, the paired difference is beyond its interval."""
        compared = self.comparisons()
        if not compared:
            return ""
        if not any(d.beyond for _, diffs in compared for d in diffs):
            return (
                "No difference is beyond its 95 % interval (paired over scenes): this evaluation cannot separate "
                "these rows."
            )
        counts = ", ".join(f"{name} on {sum(d.beyond for d in diffs)} of {len(diffs)}" for name, diffs in compared)
        return (
            f"Differences beyond their 95 % interval (paired over scenes) are in bold: against {counts}; the "
            "others are within it, no difference at this sample's size."
        )

    def differences_table(self) -> list[str]:
        """This row minus each reference row, paired over scenes; bold where beyond the interval."""
        compared = self.comparisons()
        if not compared:
            return []
        head, previous = [f"{self.name} minus"], None
        for d in compared[0][1]:
            metric, column = d.figure.rsplit("_", 1)
            column = "Avg." if column == "mean" else column
            head.append(column if metric == previous else f"{LABELS[metric]} {column}")
            previous = metric
        lines = [_row(head), _row(["---"] + ["---:"] * (len(head) - 1))]
        for name, diffs in compared:
            cells = [name]
            for d in diffs:
                scale = SCALES.get(d.figure.rsplit("_", 1)[0], 1.0)
                text = f"{d.value * scale:+.2f} ({d.low * scale:+.2f}, {d.high * scale:+.2f})"
                cells.append(f"**{text}**" if d.beyond else text)
            lines.append(_row(cells))
        return [*lines, "", self.differences_sentence(), ""]

    def _reconstruction_table(self) -> list[str]:
        rec = self.reconstruction
        assert rec is not None
        names = [n for i, n in enumerate(OCC3D_CLASS_NAMES) if i != 17]
        lines = [_row(["Method", "IoU", "mIoU", "mIoU (present)", *names]), _row(["---"] + ["---:"] * (len(names) + 3))]
        values = [rec.iou[0], rec.miou[0], rec.miou_present[0] if rec.miou_present else None, *rec.per_class[0]]
        lines.append(_row([self.name, *[_fmt(v) for v in values]]))
        intervals = self.intervals()
        if intervals:
            keys = ["iou", "miou", "miou_present", *[f"class_{c}" for c in range(len(rec.per_class[0]))]]
            lines.append(_row(["(95 % interval)", *[_span(intervals.get(k)) for k in keys]]))
        return [*lines, "", *_paragraphs(self.reading_notes())]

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
            "intervals": {k: list(v) for k, v in self.intervals().items()},
            "differences": {
                r.name: [asdict(d) | {"beyond": d.beyond} for d in self.differences(r)] for r in self.references
            },
            "notes": self.notes,
            "statistics": None if self.statistics is None else self.statistics.to_dict(),
            "references": [r.to_dict() for r in self.references],
        }

    # ---- model cards ------------------------------------------------------------------------
    def headline(self) -> dict[str, float]:
        """The figures a card reports: reconstruction IoU / mIoU / mIoU (present), or the forecasting
        row and every planning value."""
        if self.reconstruction is not None:
            rec = self.reconstruction
            present = {"miou_present": rec.miou_present[0]} if rec.miou_present else {}
            return {"iou": rec.iou[0], "miou": rec.miou[0], **present}
        return {**self.forecast_row(), **(self.planning.values if self.planning is not None else {})}

    def card_results(
        self, dataset: dict[str, str], measured_at: dict[str, float] | None = None
    ) -> list[dict[str, Any]]:
        """This evaluation as model-card results (:mod:`occworlds.cards`): one per task it measured, each
        figure rounded to 2 decimals in the unit shown with its 95 % interval, the reference rows' figures
        beside the model's. `dataset` is its name, split and version (:func:`occworlds.data.dataset_of`),
        `measured_at` the training step (and epoch) it was made at."""
        figures, intervals = self.headline(), self.intervals()
        references = {r.name: (r.headline(), r.intervals()) for r in self.references}
        if self.reconstruction is None:
            protocol = self.protocol()
        else:
            scenes = f" from {self.notes['scenes']} scenes" if "scenes" in self.notes else ""
            protocol = f"Frames: {self.notes.get('frames', '?')}{scenes}, each encoded and decoded."
        results = []
        for task, (_, metrics) in TASKS.items():
            present = [(key, scale) for key, _, scale in metrics if figures.get(key) is not None]
            if not present:
                continue
            result: dict[str, Any] = {
                "task": task,
                "dataset": dataset,
                "protocol": protocol,
                "metrics": {key: _card_value(figures[key], intervals.get(key), scale) for key, scale in present},
            }
            if measured_at:
                result["measured_at"] = measured_at
            if references:
                result["references"] = {
                    name: {
                        key: _card_value(values[key], spans.get(key), scale) for key, scale in present if key in values
                    }
                    for name, (values, spans) in references.items()
                }
            results.append(result)
        return results

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EvaluationReport:
        """A report as :meth:`to_dict` wrote it (its derived figures, intervals and differences are
        computed again from what was measured)."""
        fields = OccupancyScores.__dataclass_fields__

        def scores(part: dict[str, Any] | None) -> OccupancyScores | None:
            return None if part is None else OccupancyScores(**{k: v for k, v in part.items() if k in fields})

        planning = data.get("planning")
        statistics = data.get("statistics")
        return cls(
            name=data["name"],
            forecasting=scores(data.get("forecasting")),
            reconstruction=scores(data.get("reconstruction")),
            planning=None
            if planning is None
            else PlanningScores({k: v for k, v in planning.items() if k != "samples"}, planning["samples"]),
            fps=data.get("fps"),
            memory_mb=data.get("memory_mb"),
            notes=data.get("notes", {}),
            references=[cls.from_dict(r) for r in data.get("references", [])],
            statistics=None if statistics is None else SceneStatistics.from_dict(statistics),
        )

    @classmethod
    def load(cls, path: str | Path) -> EvaluationReport:
        """A report saved by :meth:`save`."""
        return cls.from_dict(json.loads(Path(path).read_text()))

    def save(self, path: str | Path) -> Path:
        """Write the report as JSON (and the tables as Markdown next to it, ``.md``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json_text(self.to_dict()))
        path.with_suffix(".md").write_text(self.to_markdown() + "\n")
        return path


def _card_value(value: float, interval: tuple[float, float] | None, scale: float) -> dict[str, Any]:
    out: dict[str, Any] = {"value": round(value * scale, 2)}
    if interval is not None and all(v == v for v in interval):
        out["interval"] = [round(interval[0] * scale, 2), round(interval[1] * scale, 2)]
    return out


def _paragraphs(notes: list[str]) -> list[str]:
    return [line for note in notes for line in (note, "")]


def _fmt(value: float | None, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if value is None or value != value else f"{value * scale:.{digits}f}"


def _span(interval: tuple[float, float] | None, scale: float = 1.0) -> str:
    """An interval's cell: low–high, in the unit shown."""
    if interval is None or any(v != v for v in interval):
        return "-"
    return f"{interval[0] * scale:.2f}–{interval[1] * scale:.2f}"


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"
