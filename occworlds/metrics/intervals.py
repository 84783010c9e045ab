"""95 % intervals from a bootstrap over scenes, and paired differences between rows.

Windows of one scene share its road, its agents and its ego's driving, so they move together: an
interval over windows would be far too narrow. The resampled unit is the scene. Every figure is a
ratio of sums over the whole set (OccWorld's dataset-level IoU), so a resample draws scenes with
replacement, adds their counts (:meth:`~occworlds.metrics.OccupancyIoU.scene_counts`,
:meth:`~occworlds.metrics.PlanningMetric.scene_sums`) and scores the sum, like the full set. Where
rows were trained with several seeds (the reproduction) the seeds are a second factor, crossed with
the scenes (every seed is scored on the same scenes): a resample draws seeds too and averages the
drawn seeds' figures. The interval is the percentile one, 2.5 % to 97.5 % of 2,000 resamples.

Rows scored on the same scenes are compared on the same draws: the paired difference's interval says
whether one row is better, which two rows' own intervals overlapping cannot. With few scenes the
percentile bootstrap is too narrow (it cannot see scenes unlike the few there are), so an evaluation
of fewer than :data:`FEW_SCENES` scenes says so.

numpy's generator does the drawing: scipy's ``bootstrap`` resamples observations of one level and has
no crossed second level, and would be a new dependency for what is a weighted sum and a percentile.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["FEW_SCENES", "LEVEL", "Bootstrap", "Difference", "percentile_interval"]

LEVEL = 0.95
RESAMPLES = 2000
FEW_SCENES = 10  # below this many scenes the intervals are rough: the tables say so

Figures = Callable[[np.ndarray], dict[str, np.ndarray]]  # (R, ...) summed statistics -> {figure: (R,)}


@dataclass(frozen=True)
class Difference:
    """A paired difference `row - other` on one figure, with its interval."""

    figure: str
    value: float
    low: float
    high: float

    @property
    def beyond(self) -> bool:
        """True when the interval leaves out 0: the two rows differ on this figure."""
        return self.low > 0 or self.high < 0


class Bootstrap:
    """The resamples of `scenes` scenes: one draw per resample, the same for every row scored with it, so
    that rows on the same scenes are paired; rows with as many seeds share their seeds' draws too (seed
    i of one row paired with seed i of the other). Deterministic for a given `seed`.

    >>> boot = Bootstrap(scenes=8)
    >>> boot.interval([counts], figures)  # doctest: +SKIP  counts (8, ...) per seed; {figure: (low, high)}
    """

    def __init__(self, scenes: int, *, resamples: int = RESAMPLES, seed: int = 0) -> None:
        if scenes < 1:
            raise InputError(f"A bootstrap needs one scene at least, got {scenes}.")
        self.scenes, self.resamples, self.seed = scenes, resamples, seed
        # How often each scene is drawn in each resample: (R, G), each row summing to G.
        uniform = np.full(scenes, 1 / scenes)
        self.scene_draws = np.random.default_rng(seed).multinomial(scenes, uniform, size=resamples).astype(np.float64)

    def seed_draws(self, seeds: int) -> np.ndarray:
        """(R, S) weights of each seed in each resample (how often it is drawn, over S): the mean of the
        drawn seeds' figures. The same for every row with `seeds` seeds."""
        rng = np.random.default_rng([self.seed, seeds])
        return rng.multinomial(seeds, np.full(seeds, 1 / seeds), size=self.resamples) / seeds

    def draws(self, per_seed: list[np.ndarray], figures: Figures) -> dict[str, np.ndarray]:
        """Each figure over the resamples: (R,). `per_seed` holds a (G, ...) array of each scene's
        statistics for each seed (one array for a row without seeds: a reference that learns nothing)."""
        for statistics in per_seed:
            if statistics.shape[0] != self.scenes:
                raise InputError(f"Statistics of {statistics.shape[0]} scenes for a bootstrap over {self.scenes}.")
        scored = [figures(np.tensordot(self.scene_draws, s, axes=1)) for s in per_seed]  # each {figure: (R,)}
        if len(scored) == 1:
            return scored[0]
        weights = self.seed_draws(len(scored))
        return {k: sum(weights[:, i] * s[k] for i, s in enumerate(scored)) for k in scored[0]}

    def interval(self, per_seed: list[np.ndarray], figures: Figures) -> dict[str, tuple[float, float]]:
        """The 95 % percentile interval of each figure."""
        return {k: percentile_interval(v) for k, v in self.draws(per_seed, figures).items()}

    def differences(
        self, row: list[np.ndarray], other: list[np.ndarray], figures: Figures, names: list[str] | None = None
    ) -> list[Difference]:
        """`row - other` on each figure (or those in `names`), with the interval of the paired difference."""
        ours, theirs = self.draws(row, figures), self.draws(other, figures)
        total = (_point(row, figures), _point(other, figures))
        out = []
        for name in names or list(ours):
            if name in ours and name in theirs:
                low, high = percentile_interval(ours[name] - theirs[name])
                out.append(Difference(name, float(total[0][name] - total[1][name]), low, high))
        return out


def _point(per_seed: list[np.ndarray], figures: Figures) -> dict[str, float]:
    """The figures of the whole set: the sum over scenes, averaged over seeds."""
    scored = [figures(s.sum(0)[None]) for s in per_seed]
    return {k: float(np.mean([s[k][0] for s in scored])) for k in scored[0]}


def percentile_interval(values: np.ndarray) -> tuple[float, float]:
    """The 95 % percentile interval of resampled values (those that are not finite left out)."""
    tail = (1 - LEVEL) / 2 * 100
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return float("nan"), float("nan")
    low, high = np.percentile(finite, [tail, 100 - tail])
    return float(low), float(high)
