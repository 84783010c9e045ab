"""Forecasting one scene from disk to disk: occupancy in the Occ3D layout, the trajectory as JSON."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from .data import SceneIndex, data_occupancy, read_frame, write_frame
from .hub import from_pretrained
from .models import WorldModel
from .viz import NUSCENES_LIDAR2EGO, forecast_animation, forecast_panel, render_voxels, save_gif, tile, titled

__all__ = ["draw_forecast", "forecast_scene", "locate_scene"]


def locate_scene(path: str | Path) -> tuple[SceneIndex, int]:
    """(index, scene number) for a dataset folder (its first scene) or a ``<dataset>/gts/<scene>`` folder."""
    path = Path(path)
    if (path / "index.json").is_file():
        return SceneIndex.load(path), 0
    for root in path.parents:
        if (root / "index.json").is_file():
            index = SceneIndex.load(root)
            names = [s.name for s in index.scenes]
            if path.name not in names:
                raise ValueError(f"{path}: the index at {root} has no scene {path.name!r} (it has {names[:5]}...).")
            return index, names.index(path.name)
    raise FileNotFoundError(
        f"{path} is neither a dataset folder (with index.json) nor a scene folder inside one. "
        "Make one with `occworlds data synth` or `occworlds data convert-infos`."
    )


def _status(progress: bool, line: str) -> None:
    if progress:
        print(line, file=sys.stderr, flush=True)


@torch.no_grad()
def forecast_scene(
    checkpoint: str | Path | WorldModel,
    scene: str | Path,
    out: str | Path,
    *,
    start: int = 0,
    history: int = 5,
    steps: int = 6,
    future_commands: Literal["ground_truth", "hold"] = "hold",
    pictures: bool = True,
    progress: bool = False,
) -> dict[str, Any]:
    """Observe frames ``start .. start + history - 1`` of a scene and forecast `steps` more.

    Writes ``out/gts/<scene>/<token>/labels.npz`` per forecast frame (the predicted semantics; masks all
    ones, since a forecast has no sensor), ``out/trajectory.json`` (planned positions, per-mode motions,
    the commands used and, where the scene has those frames, the ground truth) and, with `pictures`,
    ``panel.png`` (truth, forecast and errors at 1, 2, 3 s), ``forecast.gif`` and ``voxels.png`` (3D
    views of the last forecast frame and its truth). Returns what it wrote. With `progress`, each phase
    says what it does on stderr.
    """
    model = checkpoint if isinstance(checkpoint, WorldModel) else from_pretrained(checkpoint)
    if not isinstance(model, WorldModel):
        raise ValueError(f"{checkpoint} is a tokenizer; forecasting needs a world model.")
    index, s = locate_scene(scene)
    index.require_poses("forecasting")
    record = index.scenes[s]
    if start < 0 or start + history > len(record):
        raise ValueError(f"Scene {record.name} has {len(record)} frames: cannot observe {history} from frame {start}.")
    grid = tuple(index.grid_size)
    model.occupancy.check_fits(data_occupancy(index), f"Scene {record.name} of {index.root}")
    device = next(model.parameters()).device

    def frame(t: int) -> np.ndarray:
        return read_frame(index.frame_path(record, t), grid_size=grid)["semantics"]

    observed = np.stack([frame(t) for t in range(start, start + history)])
    known = min(len(record), start + history + steps)
    arrays = record.arrays
    rel_poses = torch.from_numpy(arrays["rel_poses"][start : start + history]).float()[None].to(device)
    commands = torch.from_numpy(arrays["commands"][start:known]).float()[None].to(device)
    if future_commands == "ground_truth" and known < start + history + steps:
        raise ValueError(
            f"The scene ends before {steps} future frames: use future_commands='hold' to forecast past it."
        )
    _status(progress, f"forecasting {steps} frames of {record.name} from {history} observed ...")
    result = model.eval().forecast(
        torch.from_numpy(observed)[None].to(device), rel_poses, commands, steps, future_commands=future_commands
    )
    out = Path(out)
    frames = []
    forecast = result.occupancy[0].cpu().numpy().astype(np.uint8)
    for i in range(steps):
        t = start + history + i
        token = record.frames[t]["token"] if t < len(record) else f"{record.name}-forecast-{t:04d}"
        path = out / "gts" / record.name / token / "labels.npz"
        ones = np.ones_like(forecast[i])
        write_frame(path, forecast[i], ones, ones)
        frames.append({"token": token, "path": str(path.relative_to(out)), "seconds_ahead": 0.5 * (i + 1)})
    future = arrays["rel_poses"][start + history : known]
    true_path = np.cumsum(future, 0) if len(future) == steps else None
    trajectory = {
        "scene": record.name,
        "dataset": str(index.root.resolve()),
        "observed": [record.frames[t]["token"] for t in range(start, start + history)],
        "forecast": frames,
        "frame": "the current (last observed) frame's lidar frame: x right, y forward, metres",
        "planned": result.trajectory[0].cpu().tolist(),
        "modes": {"order": ["turn_right", "turn_left", "go_straight"], "motion": result.poses[0].cpu().tolist()},
        "commands": result.commands[0].cpu().tolist(),
        "ground_truth": None if true_path is None else true_path.tolist(),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "trajectory.json").write_text(json.dumps(trajectory, indent=1))
    written = {"frames": frames, "trajectory": str(out / "trajectory.json"), "result": result, "scene": record.name}
    if pictures:
        _status(progress, f"drawing {record.name}'s panel, GIF and 3D views ...")
        truth = [frame(t) for t in range(start + history, known)] if known == start + history + steps else None
        written["pictures"] = draw_forecast(
            out,
            observed,
            forecast,
            truth,
            planned=np.asarray(trajectory["planned"]),
            true_path=true_path,
            voxel_size=index.grid["voxel_size"],
            lidar2ego=arrays["lidar2ego"][start + history - 1],
        )
    return written


def draw_forecast(
    out: Path,
    observed: np.ndarray,
    forecast: np.ndarray,
    truth: list[np.ndarray] | None,
    *,
    planned: np.ndarray,
    true_path: np.ndarray | None,
    voxel_size: float = 0.4,
    lidar2ego: np.ndarray = NUSCENES_LIDAR2EGO,
) -> list[str]:
    """The pictures of one forecast (see :func:`forecast_scene`); returns their paths."""
    steps = [s for s in (2, 4, 6) if s <= len(forecast)] or list(range(1, len(forecast) + 1))
    pick = [forecast[s - 1] for s in steps]
    scale = max(1, 192 // max(forecast.shape[1:3]))
    panel = forecast_panel(
        pick,
        None if truth is None else [truth[s - 1] for s in steps],
        observed=observed[-1],
        steps=steps,
        planned=planned,
        true_path=true_path,
        voxel_size=voxel_size,
        scale=scale,
        lidar2ego=lidar2ego,
    )
    panel.save(out / "panel.png")
    animation = forecast_animation(
        list(observed),
        list(forecast),
        truth,
        planned=planned,
        true_path=true_path,
        voxel_size=voxel_size,
        scale=scale,
        lidar2ego=lidar2ego,
    )
    save_gif(animation, out / "forecast.gif")
    cube = max(1, 256 // max(forecast.shape[1:3]))
    views = [titled(render_voxels(forecast[-1], cube=cube), f"forecast +{len(forecast) / 2:g} s")]
    if truth is not None:
        views.insert(0, titled(render_voxels(truth[-1], cube=cube), f"truth +{len(forecast) / 2:g} s"))
    tile([views]).save(out / "voxels.png")
    return [str(out / name) for name in ("panel.png", "forecast.gif", "voxels.png")]
