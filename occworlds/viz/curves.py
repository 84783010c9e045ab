"""The curves people plot: a run's training and validation records against the step (several runs
overlaid), and an evaluation's figures against the horizon for every row, with their intervals."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..contract import FRAME_RATE_HZ
from ..errors import InputError
from ..metrics.report import SCALES

__all__ = ["horizon_figure", "training_figure"]

PANEL_INCHES = (4.0, 2.8)
LABELS = {"miou": "mIoU (%)", "iou": "IoU (%)", "l2_at": "L2 at t (m)", "collision_at": "collision at t (%)"}


def _grid(panels: int) -> tuple[Figure, np.ndarray]:
    columns = min(3, panels)
    rows = -(-panels // columns)
    fig = Figure(figsize=(PANEL_INCHES[0] * columns, PANEL_INCHES[1] * rows + 0.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    for ax in axes[panels:]:
        ax.set_axis_off()
    return fig, axes


def training_figure(runs: Mapping[str, Sequence[Any]]) -> Figure:
    """A panel per logged value, the step along x: the training loss and learning rate, then every
    validation metric; one line per run, named by `runs`' keys. A run is its records (anything with
    ``kind``, ``step`` and ``values``: :func:`occworlds.train.logs.read_log` reads them)."""
    if not any(runs.values()):
        raise InputError("No records to plot: the runs' metrics.jsonl files are empty.")
    panels: list[tuple[str, str]] = [("train", "loss"), ("train", "lr")]
    validated = sorted({name for records in runs.values() for r in records if r.kind == "val" for name in r.values})
    panels += [("val", name) for name in validated]
    fig, axes = _grid(len(panels))
    for ax, (kind, name) in zip(axes, panels):
        for run, records in runs.items():
            points = [(r.step, r.values[name]) for r in records if r.kind == kind and name in r.values]
            if points:
                steps, values = zip(*points)
                ax.plot(steps, values, marker="o" if kind == "val" else None, markersize=3, label=run)
        ax.set(title=f"{'validation' if kind == 'val' else 'training'} {name}", xlabel="optimizer step")
        if name in ("loss", "lr"):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    if len(runs) > 1:
        fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=min(4, len(runs)))
    return fig


def _rows(report: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    return [report, *report.get("references", [])]


def horizon_figure(report: Mapping[str, Any]) -> Figure:
    """mIoU and IoU against the horizon (every 0.5 s step) for the report's row and its references, with
    the 95 % intervals at 1, 2 and 3 s where the report has them; L2 and collisions too when it planned.
    `report` is the JSON of ``occworlds eval --json`` (``EvaluationReport.to_dict``)."""
    if report.get("forecasting") is None:
        raise InputError(
            f"Report {report.get('name')!r} has no forecasting scores to plot against the horizon "
            "(a tokenizer's reconstruction has one figure per metric)."
        )
    metrics = ["miou", "iou"] + (["l2_at", "collision_at"] if report.get("planning") else [])
    fig, axes = _grid(len(metrics))
    rows = _rows(report)
    for ax, metric in zip(axes, metrics):
        for n, row in enumerate(rows):
            seconds, values = _curve(row, metric)
            if not values:
                continue
            (line,) = ax.plot(seconds, values, marker="o", markersize=3, label=row["name"])
            scale, intervals = SCALES.get(metric, 1.0), row.get("intervals", {})
            bars = [  # (seconds, value, interval) at the whole seconds the report has intervals for
                (s, v, intervals[f"{metric}_{s:g}s"])
                for s, v in zip(seconds, values)
                if float(s).is_integer() and f"{metric}_{s:g}s" in intervals
            ]
            if bars:
                xs, ys, spans = zip(*bars)
                low = [v - span[0] * scale for v, span in zip(ys, spans)]
                high = [span[1] * scale - v for v, span in zip(ys, spans)]
                dodge = (n - (len(rows) - 1) / 2) * 0.04  # rows' bars side by side, not on top of each other
                ax.errorbar(np.add(xs, dodge), ys, yerr=[low, high], fmt="none", ecolor=line.get_color(), capsize=3)
        ax.set(title=LABELS[metric], xlabel="horizon (s)")
        ax.grid(alpha=0.3)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=min(4, len(rows)))
    bars = "; bars: 95 % intervals over scenes" if report.get("intervals") else ""
    fig.suptitle(f"{report['name']}: figures against the horizon{bars}", fontsize="medium")
    return fig


def _curve(row: Mapping[str, Any], metric: str) -> tuple[list[float], list[float]]:
    """(seconds, values) of one row: every step of the forecasting scores, the 1 / 2 / 3 s of planning."""
    if metric in ("miou", "iou"):
        values = (row.get("forecasting") or {}).get(metric) or []
        return [(s + 1) / FRAME_RATE_HZ for s in range(len(values))], list(values)
    planning = row.get("planning") or {}
    scale = SCALES.get(metric, 1.0)
    points = [(s, planning[f"{metric}_{s}s"] * scale) for s in (1, 2, 3) if f"{metric}_{s}s" in planning]
    return [float(s) for s, _ in points], [v for _, v in points]
