"""The 3D viewer at full size: a synthetic Occ3D-size scene (200 x 200 x 16) seen as a forecast of 6
frames after 5 observed, with its truth (the forecast is the last observed frame copied: the viewer's
load does not depend on what it shows). Prints the file's size, the time to write it, and in headless
Chromium the time to the first picture, to a step of the time slider (rebuilding the cubes) and to a
render (an orbit), with the cubes drawn.

    python benchmarks/viewer.py [--grid 200 200 16]

Where ../shared holds the real Occ3D-nuScenes sample frame, a second row views it, shifted one voxel
forward per step (a real frame's noise compresses less than the synthetic world).

Chromium draws WebGL here with SwiftShader, on the CPU: a browser with a GPU renders many times faster;
the rebuild, which runs in JavaScript, is about the same.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from occworlds.data import SynthConfig, synthesize
from occworlds.viz.browser import Browser
from occworlds.viz.viewer import ViewerTime, write_viewer

STEP = """(() => { const s = document.getElementById('time'); const t = performance.now();
  s.value = String(Number(s.value) + 1); s.dispatchEvent(new Event('input')); return performance.now() - t; })()"""
# readPixels waits for the picture: a render is timed to its last pixel.
RENDER = """(() => { const gl = document.querySelector('canvas').getContext('webgl2'); const px = new Uint8Array(4);
  const t = performance.now(); for (let i = 0; i < 5; i++) { occworldsViewer.render(); gl.readPixels(0, 0, 1, 1,
  gl.RGBA, gl.UNSIGNED_BYTE, px); } return (performance.now() - t) / 5; })()"""
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "occupancy_vis_samples" / "occ3d_frame.npz"


def measure(name: str, frames: list[np.ndarray], tmp: Path) -> str:
    """One row: `frames` (11) as 5 observed, a forecast of 6 (the last observed, copied) and its truth."""
    times = [ViewerTime(f"observed {t - 4}", truth=frames[t], step=t - 4) for t in range(5)]
    times += [ViewerTime(f"+{s}", truth=frames[4 + s], forecast=frames[4], step=s) for s in range(1, 7)]
    start = time.perf_counter()
    path = write_viewer(tmp / f"{name}.html", times, title=name)
    written = time.perf_counter() - start
    with Browser((1280, 800), timeout=300) as page:
        start = time.perf_counter()
        page.open(path)
        first = time.perf_counter() - start
        cubes = page.evaluate("occworldsViewer.cubes()")
        steps = [page.evaluate(STEP) for _ in range(3)]
        render = page.evaluate(RENDER)
        errors = page.console_errors
    grid = " x ".join(map(str, frames[0].shape))
    return (
        f"| {name} | {grid} | {path.stat().st_size / 1e6:.2f} MB | {written:.2f} s | {first:.1f} s "
        f"| {np.median(steps) / 1e3:.2f} s | {render / 1e3:.2f} s | {cubes:,} | {len(errors)} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--grid", type=int, nargs=3, default=(200, 200, 16))
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        config = SynthConfig(grid_size=tuple(args.grid), frames=11)
        index = synthesize(Path(tmp) / "data", 1, config=config, progress=False)
        frames = [index.read_frame(index.scenes[0], t)["semantics"] for t in range(11)]
        rows.append(measure("synthetic", frames, Path(tmp)))
        if REAL.is_file():
            real = np.load(REAL)["semantics"]
            rows.append(measure("Occ3D sample", [np.roll(real, -t, axis=0) for t in range(11)], Path(tmp)))
    print("17 frames each: 5 observed, a forecast of 6 and its truth; Chromium headless, WebGL on SwiftShader (CPU)")
    print("| frames | grid | file | write | first picture | slider step | render | cubes | page errors |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
