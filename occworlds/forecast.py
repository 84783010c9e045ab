"""Forecasting one scene from disk to disk: occupancy in the Occ3D layout, the trajectory as JSON."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from .data import SceneRecord, data_occupancy, locate_scene, write_frame
from .data.dataset import frames_agents
from .data.geometry import step_yaws
from .ego import compose_steps, ego_steps
from .errors import InputError
from .models import Forecast, WorldModel
from .viz.files import draw_forecast, read_path

__all__ = ["forecast_scene"]


def _status(progress: bool, line: str) -> None:
    if progress:
        print(line, file=sys.stderr, flush=True)


def _write_frames(out: Path, record: SceneRecord, forecast: np.ndarray, first: int) -> list[dict[str, Any]]:
    """``out/gts/<scene>/<token>/labels.npz`` per forecast frame ``(S, X, Y, Z)`` from frame `first` on
    (masks all ones: a forecast has no sensor); each frame's token, path and time ahead."""
    frames = []
    for i, occupancy in enumerate(forecast):
        t = first + i
        token = record.frames[t]["token"] if t < len(record) else f"{record.name}-forecast-{t:04d}"
        path = out / "gts" / record.name / token / "labels.npz"
        ones = np.ones_like(occupancy)
        write_frame(path, occupancy, ones, ones)
        frames.append({"token": token, "path": str(path.relative_to(out)), "seconds_ahead": 0.5 * (i + 1)})
    return frames


def _trajectory(
    scene: str, root: Path, observed: list[str], frames: list[dict], result: Forecast, truth: np.ndarray | None
) -> dict[str, Any]:
    """trajectory.json: the planned positions, each mode's motion, the commands used, the truth if known."""
    return {
        "scene": scene,
        "dataset": str(root.resolve()),
        "observed": observed,
        "forecast": frames,
        "frame": "the current (last observed) frame's lidar frame: x right, y forward, metres",
        "planned": result.trajectory[0].cpu().tolist(),
        "modes": {"order": ["turn_right", "turn_left", "go_straight"], "motion": result.poses[0].cpu().tolist()},
        "commands": result.commands[0].cpu().tolist(),
        "ground_truth": None if truth is None else truth.tolist(),
    }


@torch.no_grad()
def forecast_scene(
    model: WorldModel,
    scene: str | Path,
    out: str | Path,
    *,
    start: int = 0,
    history: int = 5,
    steps: int = 6,
    future_commands: Literal["ground_truth", "hold"] = "ground_truth",
    pictures: bool = True,
    progress: bool = False,
) -> dict[str, Any]:
    """Observe frames ``start .. start + history - 1`` of a scene with `model` (``occworlds.from_pretrained``
    loads one) and forecast `steps` more. `future_commands`: the recorded commands of the future frames
    (OccWorld's protocol, as in the evaluation) or the current one held.

    Writes ``out/gts/<scene>/<token>/labels.npz`` per forecast frame (the predicted semantics; masks all
    ones, since a forecast has no sensor), ``out/trajectory.json`` (planned positions, per-mode motions,
    the commands used and, where the scene has those frames, the ground truth) and, with `pictures`,
    the pictures of :func:`occworlds.viz.files.draw_forecast`: ``panel.png`` (truth, forecast and errors
    at 1, 2, 3 s), ``forecast.gif`` and ``forecast.mp4``, ``voxels.png`` (3D views of the last forecast
    frame and its truth) and ``view.html`` (the 3D viewer). Returns what it wrote. With `progress`, each phase
    says what it does on stderr.
    """
    if not isinstance(model, WorldModel):
        raise InputError(f"forecast_scene needs a world model, got a {type(model).__name__}.")
    index, s = locate_scene(scene)
    index.require_poses("forecasting")
    record = index.scenes[s]
    if start < 0 or start + history > len(record):
        raise InputError(f"Scene {record.name} has {len(record)} frames: cannot observe {history} from frame {start}.")
    model.occupancy.check_fits(data_occupancy(index), f"Scene {record.name} of {index.root}")
    device = next(model.parameters()).device

    def frame(t: int) -> np.ndarray:
        return index.read_frame(record, t)["semantics"]

    observed = np.stack([frame(t) for t in range(start, start + history)])
    known = min(len(record), start + history + steps)
    arrays = record.arrays
    yaws = step_yaws(arrays["ego2global"] @ arrays["lidar2ego"])
    steps_of = ego_steps(
        {"rel_poses": torch.from_numpy(arrays["rel_poses"]).float(), "rel_yaws": torch.from_numpy(yaws)},
        model.pose_dims,
    )
    rel_poses = steps_of[start : start + history][None].to(device)
    commands = torch.from_numpy(arrays["commands"][start:known]).float()[None].to(device)
    if future_commands == "ground_truth" and known < start + history + steps:
        raise InputError(
            f"The scene ends before {steps} future frames: use future_commands='hold' to forecast past it."
        )
    fields = {}  # what the model reads of the observed frames beyond these (model.observed_inputs)
    for key in model.observed_inputs:
        if key == "agents":
            fields[key] = {k: v[None].to(device) for k, v in frames_agents(record, start, start + history).items()}
        else:
            fields[key] = torch.from_numpy(arrays[key][start : start + history])[None].to(device)
    _status(progress, f"forecasting {steps} frames of {record.name} from {history} observed ...")
    result = model.eval().forecast(
        torch.from_numpy(observed)[None].to(device),
        rel_poses,
        commands,
        steps,
        future_commands=future_commands,
        **fields,
    )
    out = Path(out)
    forecast = result.occupancy[0].cpu().numpy().astype(np.uint8)
    frames = _write_frames(out, record, forecast, start + history)
    future = steps_of[start + history : known]
    true_path = compose_steps(future)[:, :2].numpy() if len(future) == steps else None
    observed_tokens = [record.frames[t]["token"] for t in range(start, start + history)]
    trajectory = _trajectory(record.name, index.root, observed_tokens, frames, result, true_path)
    out.mkdir(parents=True, exist_ok=True)
    (out / "trajectory.json").write_text(json.dumps(trajectory, indent=1))
    written = {"frames": frames, "trajectory": str(out / "trajectory.json"), "result": result, "scene": record.name}
    if pictures:
        _status(progress, f"drawing {record.name}'s panel, animations, 3D views and viewer ...")
        written["pictures"] = [str(p) for p in draw_forecast(out, read_path(out))]  # as `occworlds viz` reads it
    return written
