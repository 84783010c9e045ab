"""An evaluation's counts scene by scene, from which every figure and its interval over scenes is made
(:mod:`.intervals`): the figures of any resample of scenes are those of its summed counts."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .intervals import Figures
from .occupancy import MOVABLE_CLASSES, scores_from_counts
from .planning import HORIZONS, planning_means

__all__ = ["FORECAST_METRICS", "STEP_OF_SECOND", "SceneStatistics", "horizon_figures", "reconstruction_figures"]

# The occupancy figures of every forecasting table and JSON, each at 1 s / 2 s / 3 s and their mean.
FORECAST_METRICS = ("miou", "miou_present", "iou", "movable_miou", "movable_iou")

# Future steps at 2 Hz that the 1 s / 2 s / 3 s columns read: indices 1, 3, 5 (OccWorld eval_metric_stp3.py).
STEP_OF_SECOND = {1: 1, 2: 3, 3: 5}


@dataclass
class SceneStatistics:
    """What each scene adds to an evaluation: its occupancy counts (G, T, C + 2, 3)
    (:func:`~occworlds.metrics.occupancy_counts`) and its planning sums (G, keys + 1), the sample count
    last. Sums over scenes give the figures; the bootstrap resamples scenes (:mod:`.intervals`).
    `classes` is C (None: the counts' rows less the occupied and movable ones; reports saved before the
    movable row have C + 1), `movable` the movable classes' rows among them."""

    scenes: list[str]
    occupancy: np.ndarray
    planning: np.ndarray | None = None
    planning_keys: list[str] = field(default_factory=list)
    classes: int | None = None
    movable: list[int] = field(default_factory=lambda: list(MOVABLE_CLASSES))

    def flat(self) -> np.ndarray:
        """(G, F): each scene's statistics in one row, what :class:`~.intervals.Bootstrap` draws."""
        parts = [self.occupancy.reshape(len(self.scenes), -1)]
        if self.planning is not None:
            parts.append(self.planning)
        return np.concatenate(parts, 1)

    def figures(self, reconstruction: bool = False) -> Figures:
        """The function from summed flat statistics (R, F) to each figure (R,) of a report's tables."""
        shape, size = self.occupancy.shape[1:], int(np.prod(self.occupancy.shape[1:]))

        def figures(flat: np.ndarray) -> dict[str, np.ndarray]:
            scores = scores_from_counts(flat[:, :size].reshape(-1, *shape), classes=self.classes, movable=self.movable)
            out = reconstruction_figures(scores) if reconstruction else horizon_figures(scores)
            if self.planning is not None:
                out.update(planning_means(flat[:, size:], self.planning_keys))
            return out

        return figures

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenes": self.scenes,
            "occupancy": self.occupancy.astype(np.int64).tolist(),  # voxel counts: whole numbers
            "planning": None if self.planning is None else self.planning.tolist(),
            "planning_keys": self.planning_keys,
            "classes": self.occupancy.shape[-2] - 2 if self.classes is None else self.classes,
            "movable": self.movable,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SceneStatistics:
        planning = data.get("planning")
        return cls(
            list(data["scenes"]),
            np.asarray(data["occupancy"], np.float64),
            None if planning is None else np.asarray(planning, np.float64),
            list(data.get("planning_keys", [])),
            data.get("classes", len(data["occupancy"][0][0]) - 1 if data["occupancy"] else None),  # C + 1 rows before
            list(data.get("movable", MOVABLE_CLASSES)),
        )


def horizon_figures(scores: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-step scores (..., T) -> the 1 s / 2 s / 3 s values and their mean of each metric: the keys
    ``miou_1s`` ... ``iou_mean`` of every table and JSON."""
    out = {}
    for metric in FORECAST_METRICS:
        values = scores.get(metric)
        if values is None or values.shape[-1] == 0:
            continue
        picked = [values[..., STEP_OF_SECOND[s]] for s in HORIZONS if STEP_OF_SECOND[s] < values.shape[-1]]
        out.update({f"{metric}_{s}s": v for s, v in zip(HORIZONS, picked)})
        if len(picked) == len(HORIZONS):
            out[f"{metric}_mean"] = sum(picked) / len(picked)
    return out


def reconstruction_figures(scores: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """One pooled step's scores -> ``iou``, ``miou``, ``miou_present`` and ``class_<c>`` per class."""
    out = {metric: scores[metric][..., 0] for metric in ("iou", "miou", "miou_present")}
    per_class = scores["per_class"][..., 0, :]
    out.update({f"class_{c}": per_class[..., c] for c in range(per_class.shape[-1])})
    return out
