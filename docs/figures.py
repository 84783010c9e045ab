"""Regenerates the pictures in docs/images: ``python docs/figures.py``."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from occworlds.data import SynthConfig, read_frame, synthesize
from occworlds.demo import run_demo
from occworlds.viz import bev_image

IMAGES = Path(__file__).parent / "images"


def synthetic_frames() -> None:
    """Four frames (every 2 s) of a full-size synthetic scene: bird's-eye semantics, then camera visibility."""
    with tempfile.TemporaryDirectory() as tmp:
        index = synthesize(tmp, 1, seed=0, config=SynthConfig(frames=40), first_scene=1, progress=False)
        scene = index.scenes[0]
        tiles = []
        for t in (0, 12, 24, 36):
            frame = read_frame(index.frame_path(scene, t))
            top = bev_image(frame["semantics"])
            seen = frame["mask_camera"].any(-1)[::-1, ::-1]
            shaded = np.where(seen[..., None], top, (top * 0.35).astype(np.uint8))
            tile = Image.fromarray(np.concatenate([top, shaded], 0)).resize((200, 400), Image.NEAREST)
            draw = ImageDraw.Draw(tile)
            draw.text((4, 2), f"t = {t / 2:.0f} s", fill=(0, 0, 0))
            draw.polygon([(100, 94), (95, 106), (105, 106)], fill=(255, 0, 0))  # the ego, heading up
            tiles.append(np.asarray(tile))
    IMAGES.mkdir(exist_ok=True)
    Image.fromarray(np.concatenate(tiles, 1)).save(IMAGES / "synthetic_frames.png")


def demo_panel() -> None:
    """The README's picture: the first scene of `occworlds demo`, as the demo draws it."""
    with tempfile.TemporaryDirectory() as tmp:
        result = run_demo(tmp, scenes=1, progress=False)
        shutil.copy(next(p for p in result.pictures if p.name == "panel.png"), IMAGES / "demo_panel.png")


if __name__ == "__main__":
    synthetic_frames()
    demo_panel()
