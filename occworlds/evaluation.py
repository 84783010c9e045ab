"""Running the evaluation protocol: reconstruction, 4D forecasting and planning, as OccWorld runs them.

Forecasting (OccWorld ``eval_metric_stp3.py`` with ``config/occworld.py``): every window of 11 frames,
5 observed (the current one last) and 6 forecast; occupancy metrics per future step; the planned
trajectory against a ground-truth trajectory (OccWorld's planning target, or the exact one: see
:mod:`occworlds.metrics.planning`), with the agents of the first forecast frame (the window's frame 5,
OccWorld's reference frame) as obstacles.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from .contract import OccupancySpec
from .data import OccupancyWindows, SceneIndex, collate_windows, data_occupancy
from .ego import ego_steps
from .errors import InputError
from .metrics import (
    EvaluationReport,
    OccupancyIoU,
    PlanningMetric,
    PlanningTarget,
    SceneStatistics,
    agent_occupancy,
    device_name,
    ground_truth_trajectory,
)
from .models.baselines import BASELINES, CopyLast
from .models.world_model import OBSERVED_INPUTS, Forecast, WorldModel
from .tokenizers.base import Tokenizer

__all__ = [
    "MASKS",
    "REFERENCES",
    "SETTING_REFERENCES",
    "evaluate_forecast_copies",
    "evaluate_forecasting",
    "evaluate_reconstruction",
    "evaluate_references",
    "forecast_windows",
    "references_for",
]

REFERENCES = ("copy-last", "copy-warped")  # the rows every forecasting table reads a model against
# Beside them, the strongest copy of each trajectory setting: one that knows only the past where the
# model plans its own trajectory, the true ego future with the agents at constant velocity where the
# model is given that future (docs/evaluation.md, "Reference rows").
SETTING_REFERENCES = {"planned": "past-motion", "ground_truth": "warp+agents-cv"}


def references_for(trajectory: str = "planned") -> tuple[str, ...]:
    """The reference rows of a forecasting table in the `trajectory` setting (``planned``, ``ground_truth``)."""
    return (*REFERENCES, SETTING_REFERENCES[trajectory])


MASKS = ("none", "camera", "lidar")  # what is scored: every voxel, or those inside mask_camera / mask_lidar
Mask = Literal["none", "camera", "lidar"]

AGENT_FIELDS = ("boxes", "box_classes", "box_fut_trajs", "box_fut_masks", "box_fut_yaws")


def _check_fits(model: torch.nn.Module, windows: OccupancyWindows) -> None:
    """Score a model only on data of the occupancy it expects; otherwise say what differs and how to adapt."""
    expected = getattr(model, "occupancy", None)
    if isinstance(expected, OccupancySpec):
        expected.check_fits(data_occupancy(windows.index), f"The data at {windows.index.root}")


def _mask_of(batch: dict, mask: Mask, steps: slice) -> torch.Tensor | None:
    """The voxels to score of a batch's frames `steps`: all (None), or those inside one of its masks."""
    return None if mask == "none" else batch[f"mask_{mask}"][:, steps]


def _check_mask(windows: OccupancyWindows, mask: Mask) -> None:
    if mask not in MASKS:
        raise InputError(f"mask must be one of {', '.join(MASKS)}, got {mask!r}.")
    held = windows.index.grid.get("masks", ["lidar", "camera"])
    if mask != "none" and mask not in held:
        origin = windows.index.provenance.get("convert", {}).get("from", "its source")
        other = f" or inside the {held[0]} mask (--mask {held[0]})" if held else ""
        raise InputError(
            f"The frames at {windows.index.root} carry no {mask} mask ({origin}'s files have none, so every voxel "
            f"counts as observed there): score every voxel (--mask none){other}."
        )


def forecast_windows(
    data: str | Path | SceneIndex,
    *,
    history: int = 5,
    steps: int = 6,
    planning: bool | None = None,
    occworld_windows: bool = False,
) -> OccupancyWindows:
    """The sequential windows of `history` observed and `steps` forecast frames of a dataset.

    With `planning` every window also has the frame after it, which the planning target needs
    (:class:`~occworlds.data.OccupancyWindows`' ``next_frame``); without, windows run to each scene's
    last frame and only occupancy is scored. The default, None, plans where the data allows: every
    window with its next frame, or, where no scene is long enough for one, occupancy alone (an 11-frame
    sequence forecasts 6 frames from 5).
    """
    window = history + steps
    data = data if isinstance(data, SceneIndex) else SceneIndex.load(data)  # loaded once for both attempts
    if planning is not False:
        try:
            return OccupancyWindows(data, window, mode="sequential", occworld_windows=occworld_windows)
        except ValueError:
            if planning:
                raise
    return OccupancyWindows(data, window, mode="sequential", next_frame=False)


def _device_of(module: torch.nn.Module) -> torch.device:
    return next(module.parameters(), torch.empty(0)).device  # a baseline has no parameters: the CPU


def _observed_part(field: torch.Tensor | dict, history: int) -> torch.Tensor | dict:
    """A window's field (B, T, ...), or a dict of them (its ``agents``), cut to the observed frames."""
    if isinstance(field, dict):
        return {k: v[:, :history] for k, v in field.items()}
    return field[:, :history]


def _timed_forecast(
    model: WorldModel | CopyLast,
    batch: dict,
    device: torch.device,
    history: int,
    steps: int,
    future_commands: str,
    trajectory: str,
    copies: Sequence[Mapping[str, Any]] | None,
) -> tuple[list[Forecast], float]:
    """The forecast of one batch of windows, or one per setting of the copy options in `copies`
    (:meth:`WorldModel.forecast_copies`), and its wall time (the GPU synchronised around it)."""
    occ = batch["occ"].to(device)
    # The ego steps the model reads: (x, y), OccWorld's, unless it says it plans turns too.
    rel_poses = ego_steps(batch, getattr(model, "pose_dims", 2)).to(device)
    commands = batch["commands"].to(device)
    # A reference that reads the true future (copy-warped: the ego poses) gets those fields of the
    # window; models never do.
    extra = {key: batch[key] for key in getattr(model, "oracle_inputs", ())}
    if trajectory == "ground_truth":
        extra["future_poses"] = rel_poses[:, history : history + steps]
    # What a model reads of the observed frames besides their occupancy, ego steps and commands (the
    # boxes and poses of copy_agents, the lidar mounting of voxel_copy_origin): the history's part.
    for key in getattr(model, "observed_inputs", ()) if copies is None else OBSERVED_INPUTS:
        extra[key] = _observed_part(batch[key], history)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    observed = (occ[:, :history], rel_poses[:, :history], commands[:, : history + steps])
    if copies is None:
        out = [model.forecast(*observed, steps, future_commands=future_commands, **extra)]
    else:
        out = model.forecast_copies(*observed, steps, copies=copies, future_commands=future_commands, **extra)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return out, time.perf_counter() - start


def _score_plans(
    planning: PlanningMetric, plans: torch.Tensor, batch: dict, history: int, steps: int, target: PlanningTarget
) -> None:
    """Score each window's planned trajectory against the truth and the agents of its first forecast frame."""
    truth = ground_truth_trajectory(
        batch["rel_poses"], batch["ego_future"], batch["ego_future_valid"], history, steps, target
    )
    agents = batch["agents"]
    for b in range(plans.shape[0]):
        valid = agents["valid"][b, history].numpy()
        reference = (agents[k][b, history].numpy()[valid] for k in AGENT_FIELDS)
        obstacles = agent_occupancy(*reference, steps=steps)
        planning.update(plans[b].cpu().numpy(), truth[b].numpy(), obstacles, scene=batch["scene"][b])


@torch.no_grad()
def evaluate_forecasting(
    model: WorldModel | CopyLast,
    windows: OccupancyWindows,
    *,
    history: int = 5,
    steps: int = 6,
    batch_size: int = 1,
    mask: Mask = "none",
    future_commands: Literal["ground_truth", "hold"] = "ground_truth",
    planning_target: PlanningTarget = "occworld",
    trajectory: Literal["planned", "ground_truth"] = "planned",
    limit: int | None = None,
    progress: bool = True,
    name: str | None = None,
) -> EvaluationReport:
    """Forecasting IoU / mIoU per step and planning L2 / collision over `windows` (sequential windows of
    ``history + steps`` frames, :func:`forecast_windows`; planning is scored where every window has the
    frame after it). ``mask="camera"`` scores only voxels inside ``mask_camera`` (Occ3D's convention;
    OccWorld scores all), ``"lidar"`` inside ``mask_lidar``. `planning_target` is OccWorld's approximate ground-truth
    trajectory or the ``exact`` one. ``trajectory="ground_truth"`` feeds a world model the true ego
    steps of the forecast frames instead of its planned ones (DOME's "GT trajectory" setting: not
    comparable with planned rows, and its planning scores say nothing). FPS counts future frames per
    second of forecast wall time."""
    options = dict(history=history, steps=steps, batch_size=batch_size, mask=mask, future_commands=future_commands)
    options |= dict(planning_target=planning_target, trajectory=trajectory, limit=limit, progress=progress)
    return _evaluate(model, windows, {name or model.name: None}, **options)[0]


@torch.no_grad()
def evaluate_forecast_copies(
    model: WorldModel, windows: OccupancyWindows, copies: Mapping[str, Mapping[str, Any]], **options: Any
) -> list[EvaluationReport]:
    """:func:`evaluate_forecasting` of `model` under each of `copies` ({report name: a setting of
    :data:`~occworlds.models.world_model.COPY_OPTIONS`}), all from one rollout per window
    (:meth:`WorldModel.forecast_copies`): the same forecasts as building the model with each setting and
    evaluating it, at the cost of one evaluation and the copies. Their FPS is the shared forecast's."""
    return _evaluate(model, windows, dict(copies), **options)


def _evaluate(
    model: WorldModel | CopyLast,
    windows: OccupancyWindows,
    copies: dict[str, Mapping[str, Any] | None],
    *,
    history: int = 5,
    steps: int = 6,
    batch_size: int = 1,
    mask: Mask = "none",
    future_commands: Literal["ground_truth", "hold"] = "ground_truth",
    planning_target: PlanningTarget = "occworld",
    trajectory: Literal["planned", "ground_truth"] = "planned",
    limit: int | None = None,
    progress: bool = True,
) -> list[EvaluationReport]:
    """The reports of :func:`evaluate_forecasting`, one per name of `copies`: the model as it is where
    the only copy is None, else each setting of the copy options."""
    if windows.window < history + steps:
        raise InputError(
            f"Windows of {windows.window} frames cannot hold {history} observed + {steps} forecast frames."
        )
    windows.index.require_poses("forecasting and planning")
    _check_fits(model, windows)
    _check_mask(windows, mask)
    planned = windows.next_frame
    model.eval()
    device = _device_of(model)
    grid = windows.index.grid  # the dataset's classes, which a world model's must match
    scored = {name: OccupancyIoU(steps, grid["num_classes"], grid["free_class"]) for name in copies}
    settings = None if list(copies.values()) == [None] else list(copies.values())
    planning = PlanningMetric()  # the copies share the plan
    loader = DataLoader(windows, batch_size=batch_size, shuffle=False, collate_fn=collate_windows)
    total = len(loader) if limit is None else min(limit, len(loader))
    seconds, frames = 0.0, 0
    for i, batch in enumerate(tqdm(loader, total=total, desc="evaluating", unit="batch", disable=not progress)):
        if i == total:
            break
        occ = batch["occ"].to(device)
        out, took = _timed_forecast(model, batch, device, history, steps, future_commands, trajectory, settings)
        seconds, frames = seconds + took, frames + occ.shape[0] * steps
        future = slice(history, history + steps)
        for occupancy, forecast in zip(scored.values(), out, strict=True):
            occupancy.update(forecast.occupancy, occ[:, future], _mask_of(batch, mask, future), scenes=batch["scene"])
        if planned:
            _score_plans(planning, out[0].trajectory, batch, history, steps, planning_target)
    notes = {
        "windows": total * batch_size if limit else len(windows),
        "scenes": len(windows.starts),
        "dropped_scenes": dict(windows.dropped),
        "history": history,
        "steps": steps,
        "mask": mask,
        "planning": planned,
        "future_commands": future_commands,
        "planning_target": planning_target,
        "trajectory": trajectory,
        "occworld_windows": windows.occworld_windows,
        "device": device_name(device),
        "batch_size": batch_size,
        "dataset": str(windows.index.root),
    }
    plans = planning.compute() if planned else None
    return [
        EvaluationReport(
            name=name,
            forecasting=occupancy.compute(),
            planning=plans,
            fps=frames / seconds if seconds else None,
            statistics=_statistics(occupancy, planning if planned else None),
            notes=notes | ({"copy": dict(copies[name])} if settings else {}),
        )
        for name, occupancy in scored.items()
    ]


def evaluate_references(
    windows: OccupancyWindows, names: tuple[str, ...] = REFERENCES, **options: object
) -> list[EvaluationReport]:
    """The reference rows (:data:`~occworlds.models.baselines.BASELINES`) on the same windows and
    protocol `options` as :func:`evaluate_forecasting`; they compute nothing, so they have no FPS."""
    spec = OccupancySpec.from_grid(windows.index.grid)
    reports = []
    for name in names:
        if name not in BASELINES:
            raise InputError(f"Unknown reference {name!r}; choose from {', '.join(BASELINES)}.")
        report = evaluate_forecasting(BASELINES[name](spec), windows, name=name, **options)
        report.fps = None
        reports.append(report)
    return reports


@torch.no_grad()
def evaluate_reconstruction(
    tokenizer: Tokenizer,
    windows: OccupancyWindows,
    *,
    mask: Mask = "none",
    limit: int | None = None,
    progress: bool = True,
    name: str = "tokenizer",
) -> EvaluationReport:
    """Reconstruction IoU / mIoU (the papers' "0 s") of ``decode(encode(x))`` over every frame of
    `windows`, all frames pooled into one dataset-level confusion matrix."""
    _check_fits(tokenizer, windows)
    _check_mask(windows, mask)
    tokenizer.eval()
    device = _device_of(tokenizer)
    metric = OccupancyIoU(1, tokenizer.num_classes, tokenizer.cfg.free_class)
    loader = DataLoader(windows, batch_size=1, shuffle=False, collate_fn=collate_windows)
    total = len(loader) if limit is None else min(limit, len(loader))
    frames = 0
    for i, batch in enumerate(tqdm(loader, total=total, desc="reconstructing", unit="window", disable=not progress)):
        if i == total:
            break
        occ = batch["occ"].to(device)
        pred = tokenizer.decode(tokenizer.encode(occ)).argmax(-1)
        frames_as_steps = (-1, 1, *occ.shape[2:])  # (B * T, 1, X, Y, Z): every frame one sample of one step
        scored = _mask_of(batch, mask, slice(None))
        metric.update(
            pred.reshape(frames_as_steps),
            occ.reshape(frames_as_steps),
            None if scored is None else scored.reshape(frames_as_steps),
            scenes=[scene for scene in batch["scene"] for _ in range(occ.shape[1])],
        )
        frames += occ.shape[0] * occ.shape[1]
    return EvaluationReport(
        name=name,
        reconstruction=metric.compute(),
        statistics=_statistics(metric),
        notes={"frames": frames, "scenes": len(metric.scenes), "mask": mask},
    )


def _statistics(occupancy: OccupancyIoU, planning: PlanningMetric | None = None) -> SceneStatistics:
    """Each scene's counts and sums, for the report's intervals; planning's scenes are occupancy's."""
    scenes, counts = occupancy.scene_counts()
    movable = {"movable": occupancy.movable_rows}
    if planning is None:
        return SceneStatistics(scenes, counts, **movable)
    planned, keys, sums = planning.scene_sums()
    by_scene = dict(zip(planned, sums))
    rows = [by_scene.get(scene, np.zeros(len(keys) + 1)) for scene in scenes]
    return SceneStatistics(scenes, counts, np.stack(rows) if rows else sums, keys, **movable)
