"""Regenerates the pictures in docs/images (docs/pictures.md names each one's command):

    python docs/figures.py

Everything comes from the synthetic world and the bundled model, so the pictures are ours to publish.
The viewer's screenshots need a Chromium-family browser (Debian: ``apt-get install chromium``).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from occworlds.data import SynthConfig, read_frame, synthesize
from occworlds.demo import run_demo
from occworlds.viz import bev_image

IMAGES = Path(__file__).parent / "images"
DPI = "100"  # docs pictures: legible on a page, light in the repository


def occworlds(*args: str) -> None:
    """Run one command of the CLI, as docs/pictures.md shows it."""
    subprocess.run([sys.executable, "-m", "occworlds", *args], check=True)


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
    Image.fromarray(np.concatenate(tiles, 1)).save(IMAGES / "synthetic_frames.png")


def demo_pictures(tmp: Path) -> None:
    """The demo's pictures of its first scene, its report against the horizon, and the viewer."""
    result = run_demo(tmp / "demo", scenes=1, progress=False)
    scene = next(p for p in result.pictures if p.name == "panel.png").parent
    occworlds("viz", str(scene), "--dpi", DPI, "--no-video")
    for name in ("panel.png", "voxels.png", "forecast.gif"):
        shutil.copy(scene / name, IMAGES / f"demo_{name}")
    occworlds("plot", str(result.saved), "--out", str(IMAGES / "demo_horizons.png"), "--dpi", DPI)
    occworlds("view", str(scene), "--screenshot", str(IMAGES / "viewer.png"))
    frame = next((scene.parent / "data" / "gts" / scene.name).iterdir()) / "labels.npz"
    occworlds("viz", str(frame), "--out", str(IMAGES / "frame_sheet.png"), "--dpi", DPI)


def training_curves(tmp: Path) -> None:
    """Two short tokenizer runs that differ in their learning rate, overlaid."""
    occworlds(
        "data", "synth", "--out", str(tmp / "small"), "--scenes", "3", "--frames", "12", "--grid", "32", "32", "8"
    )
    for name, lr in (("lr-2e-3", "2e-3"), ("lr-5e-4", "5e-4")):
        sets = [f"data.root={tmp / 'small'}", f"data.val_root={tmp / 'small'}", "val_every=2", f"optim.lr={lr}"]
        sets += ["model.tokenizer.grid_size=[32, 32, 8]", "log_every=2", "trackers=[]"]
        overrides = [arg for item in sets for arg in ("--set", item)]
        occworlds(
            "train",
            "tokenizer",
            "--config",
            "synthetic-v1/tokenizer",
            "--out",
            str(tmp / name),
            "--max-steps",
            "40",
            *overrides,
        )
    occworlds("plot", str(tmp / "lr-2e-3"), str(tmp / "lr-5e-4"), "--out", str(IMAGES / "curves.png"), "--dpi", DPI)


if __name__ == "__main__":
    IMAGES.mkdir(exist_ok=True)
    synthetic_frames()
    with tempfile.TemporaryDirectory() as folder:
        demo_pictures(Path(folder))
        training_curves(Path(folder))
