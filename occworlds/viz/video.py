"""Animations of a scene or a forecast, one frame per 0.5 s step: GIF (Pillow) and MP4 (H.264 through
imageio-ffmpeg's bundled ffmpeg, the ``video`` extra)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from ..contract import FRAME_RATE_HZ
from ..errors import InputError, MissingExtraError

__all__ = ["ANIMATION_FORMATS", "save_animation"]

ANIMATION_FORMATS = (".gif", ".mp4")


def save_animation(frames: Sequence[np.ndarray], path: str | Path, *, fps: float = FRAME_RATE_HZ) -> Path:
    """Write (H, W, 3) uint8 `frames` of one size as a looping GIF or an MP4, after `path`'s suffix
    (real time at 2 Hz by default)."""
    path = Path(path)
    if path.suffix not in ANIMATION_FORMATS:
        raise InputError(f"{path}: an animation is written as .gif or .mp4; got {path.suffix!r}.")
    sizes = {f.shape for f in frames}
    if len(sizes) != 1:
        raise InputError(f"The frames of an animation must share one size; got {sorted(sizes)}.")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        first, *rest = [Image.fromarray(f).convert("P", palette=Image.Palette.ADAPTIVE) for f in frames]
        first.save(path, save_all=True, append_images=rest, duration=round(1000 / fps), loop=0)
        return path
    try:
        import imageio_ffmpeg
    except ImportError as error:
        raise MissingExtraError(
            f'Writing {path.name} needs imageio-ffmpeg: pip install "occworlds[video]" (or write a .gif).'
        ) from error
    H, W, _ = frames[0].shape
    padded = [np.pad(f, ((0, H % 2), (0, W % 2), (0, 0)), mode="edge") for f in frames]  # yuv420p: even sides
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (W + W % 2, H + H % 2),
        fps=fps,
        codec="libx264",
        pix_fmt_out="yuv420p",
        macro_block_size=1,
        output_params=["-movflags", "+faststart"],  # playable while it downloads
    )
    writer.send(None)  # start ffmpeg
    for frame in padded:
        writer.send(np.ascontiguousarray(frame).tobytes())
    writer.close()
    return path
