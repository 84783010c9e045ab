"""Animated GIFs of a scene or a forecast, one frame per 0.5 s step."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from ..contract import FRAME_RATE_HZ
from .bev import NUSCENES_LIDAR2EGO, draw_bev
from .panels import tile, titled

__all__ = ["forecast_animation", "save_gif"]


def save_gif(frames: Sequence[Image.Image], path: str | Path, *, seconds_per_frame: float = 1 / FRAME_RATE_HZ) -> Path:
    """Write `frames` as a looping GIF (real time at 2 Hz by default)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    first, *rest = [f.convert("P", palette=Image.Palette.ADAPTIVE) for f in frames]
    first.save(path, save_all=True, append_images=rest, duration=int(seconds_per_frame * 1000), loop=0)
    return path


def forecast_animation(
    observed: Sequence[np.ndarray],
    forecast: Sequence[np.ndarray],
    truth: Sequence[np.ndarray] | None = None,
    *,
    planned: np.ndarray | None = None,
    true_path: np.ndarray | None = None,
    voxel_size: float = 0.4,
    scale: int = 3,
    lidar2ego: np.ndarray = NUSCENES_LIDAR2EGO,
) -> list[Image.Image]:
    """Frames of a GIF: the observed history, then the forecast beside the ground truth (when given),
    each titled with its time relative to the present; trajectories grow with the forecast."""
    frames = []
    for t, frame in enumerate(observed):
        title = f"observed {(t - len(observed) + 1) / FRAME_RATE_HZ:+g} s"
        view = titled(draw_bev(frame, voxel_size=voxel_size, scale=scale), title)
        frames.append(tile([[view, view]] if truth is not None else [[view]]))
    for step, frame in enumerate(forecast, 1):
        paths = {
            k: np.asarray(v)[:step] for k, v in (("ground truth", true_path), ("planned", planned)) if v is not None
        }
        title = f"+{step / FRAME_RATE_HZ:g} s"
        view = titled(draw_bev(frame, voxel_size=voxel_size, scale=scale, trajectories=paths), f"forecast {title}")
        row = [view]
        if truth is not None:
            row.append(
                titled(
                    draw_bev(truth[step - 1], voxel_size=voxel_size, scale=scale, trajectories=paths), f"truth {title}"
                )
            )
        frames.append(tile([row]))
    return frames
