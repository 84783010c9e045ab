"""The main job: a pretrained world model forecasts a few scenes, scored and drawn, offline in a minute.

Without ``--scene`` the scenes come from the synthetic world, numbered from 1000 on: none of them was
in the bundled model's training (scenes 0-23) or validation (100-103) data.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from .data import SceneIndex, SynthConfig, synthesize
from .data.fit import crop_like
from .errors import InputError
from .evaluation import evaluate_forecasting, evaluate_references, forecast_windows, references_for
from .forecast import forecast_scene
from .metrics import EvaluationReport
from .models import WorldModel, from_pretrained

__all__ = ["DEFAULT_MODEL", "DemoResult", "run_demo"]

DEFAULT_MODEL = "cascadeocc-tiny.synthetic"
FIRST_DEMO_SCENE = 1000


@dataclass
class DemoResult:
    """What ``occworlds demo`` produced: the evaluation report (also saved as ``report.json``, every figure
    with its interval, and ``report.md``) and the pictures it wrote."""

    report: EvaluationReport
    saved: Path
    pictures: list[Path]
    out: Path
    seconds: float


def run_demo(
    out: str | Path,
    *,
    model: str | Path = DEFAULT_MODEL,
    scenes: int = 3,
    scene: str | Path | None = None,
    crop: bool = False,
    frames: int = 16,
    history: int = 5,
    seed: int = 0,
    progress: bool = True,
) -> DemoResult:
    """Forecast 3 s (6 frames) from `history` observed frames (2 s: 5) on every window of `scenes`
    synthetic scenes of `frames` frames (or of the dataset at `scene`, fitted to the model with `crop`),
    print-ready, with pictures of the first window of each scene under ``out/<scene>/``. Planning is
    scored where every window has the frame after it (:func:`~occworlds.evaluation.forecast_windows`)."""
    started = time.perf_counter()
    out = Path(out)
    world_model = from_pretrained(model)
    if not isinstance(world_model, WorldModel):
        raise InputError(f"{model} is a tokenizer; the demo needs a world model (see occworlds zoo list).")
    if scene is None:
        grid = tuple(world_model.tokenizer.grid_size)
        config = SynthConfig(grid_size=grid, frames=frames)
        # out/data is the demo's own: a rerun replaces it whole
        data = out / "data"
        index = synthesize(
            data, scenes, seed=seed, config=config, first_scene=FIRST_DEMO_SCENE, overwrite=True, progress=progress
        )
    elif crop:
        index = crop_like(scene, out / "data", world_model.occupancy, overwrite=True, progress=progress)
    else:
        index = SceneIndex.load(scene)
    windows = forecast_windows(index, history=history)
    report = evaluate_forecasting(world_model, windows, history=history, progress=progress, name=str(model))
    report.references = evaluate_references(windows, references_for(), history=history, progress=False)  # to beat
    pictures = []
    for record in index.scenes[:scenes]:
        written = forecast_scene(
            world_model,
            index.root / "gts" / record.name,
            out / record.name,
            history=history,
            progress=progress,
        )
        pictures += [Path(p) for p in written["pictures"]]
    return DemoResult(report, report.save(out / "report.json"), pictures, out, time.perf_counter() - started)
