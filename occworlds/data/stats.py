"""How often each class occurs in a dataset, and the cross-entropy weights that balance them.

In a driving scene three quarters of the voxels are free and a traffic cone is one voxel in 50,000
(synthetic-v1's training split): with an unweighted cross-entropy a tokenizer learns the road and the
buildings and leaves the small classes at zero IoU (docs/tokenizers.md, "Small classes"). Weights
``(f_max / f_c) ** power`` give the rare classes the gradient they lack; ``power = 0.5`` (inverse square
root of the frequency) is the usual compromise between none (0) and full balance (1), which floods the
output with false alarms of the rare classes.

    occworlds data stats data/synthetic-v1/train     # the table and a `class_weights:` line for a recipe

:func:`data_occupancy` gives the :class:`~occworlds.contract.OccupancySpec` of a dataset, the layer its
road lies in measured (:mod:`occworlds.data.ground`), which a checkpoint records and a model compares new data against.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..contract import OccupancySpec
from ..errors import InputError
from .ground import ground_layer, road_surface
from .index import SceneIndex

__all__ = ["balanced_class_weights", "class_frequencies", "data_occupancy", "measure_ground"]


def class_frequencies(index: SceneIndex | str | Path) -> np.ndarray:
    """``(K,)`` the fraction of all voxels of every frame of `index` that holds each class."""
    index = index if isinstance(index, SceneIndex) else SceneIndex.load(index)
    K = index.grid["num_classes"]
    counts = np.zeros(K, np.int64)
    for scene in index.scenes:
        for t in range(len(scene)):
            frame = index.read_frame(scene, t)
            counts += np.bincount(frame["semantics"].reshape(-1), minlength=K)
    return counts / max(counts.sum(), 1)


def measure_ground(index: SceneIndex, frames: int = 16) -> int | None:
    """The ground layer (:func:`~occworlds.data.ground.ground_layer`: the lowest layer holding the road
    surface of at least 5 % of the road's columns) over up to `frames` frames spread over the scenes;
    None when no frame shows road."""
    road = index.labels.road_id
    picks = [(scene, t) for scene in index.scenes for t in range(len(scene))]
    sample = picks[:: max(1, len(picks) // frames)][:frames]
    return ground_layer([road_surface(index.read_frame(scene, t)["semantics"], road) for scene, t in sample])


def data_occupancy(index: SceneIndex | str | Path) -> OccupancySpec:
    """The occupancy a dataset holds: its index's grid, voxels and classes, and its measured ground layer."""
    index = index if isinstance(index, SceneIndex) else SceneIndex.load(index)
    spec = OccupancySpec.from_grid(index.grid)
    return spec if spec.ground_layer is not None else replace(spec, ground_layer=measure_ground(index))


def balanced_class_weights(frequencies: np.ndarray, power: float = 0.5) -> tuple[float, ...]:
    """Cross-entropy weights ``(f_max / f_c) ** power``, 1 for the most frequent class; a class that never
    occurs gets the largest weight of the others (it has no voxel to weigh, so the value is moot)."""
    f = np.asarray(frequencies, np.float64)
    if f.ndim != 1 or not (f > 0).any():
        raise InputError(f"frequencies must be a (K,) array with some class present, got {f}.")
    weights = np.where(f > 0, (f.max() / np.where(f > 0, f, 1.0)) ** power, 0.0)
    weights[f == 0] = weights.max()
    return tuple(round(float(w), 2) for w in weights)
