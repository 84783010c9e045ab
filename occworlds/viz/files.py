"""``occworlds viz``: pictures of whatever occupancy is on disk."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..contract import FRAME_RATE_HZ
from ..data import SceneIndex, locate_scene, read_frame
from ..data.formats import read_source_frame
from ..data.labels import OCC3D_NUSCENES, LabelScheme, remap_frame
from ..errors import InputError
from .animation import forecast_animation, save_gif
from .bev import NUSCENES_LIDAR2EGO, draw_bev
from .panels import forecast_panel, scene_sheet, tile, titled
from .voxels import render_voxels

__all__ = ["draw_forecast", "render_path"]


def _drawn(semantics: np.ndarray, scheme: LabelScheme) -> np.ndarray:
    """The Occ3D-nuScenes ids that the palettes colour, for labels of any scheme."""
    return remap_frame({"semantics": semantics}, scheme, OCC3D_NUSCENES)[0]["semantics"]


def render_path(path: str | Path, out: str | Path | None = None) -> list[Path]:
    """Draw `path` and return the files written:

    - a frame file of any known format (``labels.npz``, OpenOcc's, Waymo's, a SurroundOcc ``.npy``...): its
      bird's-eye view, 3D view, side and front cuts, into `out` when it names a ``.png`` file, else into
      the folder `out` as ``<name>.png`` (default: ``PATH.png`` beside it);
    - a folder written by ``occworlds forecast``: its panel, GIF and 3D views, again (into `out`, default
      the folder itself), with the ground truth when the dataset it names is still there;
    - a dataset folder (its first scene) or a scene folder inside one: a GIF of the scene and the sheet of
      its first frame (into `out`, default ``./<scene>-viz``).
    """
    path = Path(path)
    single = path.suffix in (".npz", ".npy")
    if out is not None and Path(out).suffix and not (single and Path(out).suffix == ".png"):
        raise InputError(
            f"--out {out}: a labels.npz is drawn into one .png file or a folder; a forecast or a scene into a "
            "folder (it writes several files). Give a folder, or a .png for a labels.npz."
        )
    if single:
        if out is None:
            target = path.with_suffix(".png")
        else:
            name = path.parent.name if path.stem == "labels" and path.parent.name else path.stem  # <token>/labels.npz
            target = Path(out) if Path(out).suffix == ".png" else Path(out) / f"{name}.png"
        target.parent.mkdir(parents=True, exist_ok=True)
        arrays, fmt, scheme = read_source_frame(path)
        scene_sheet(_drawn(arrays["semantics"], scheme), voxel_size=fmt.voxel_size).save(target)
        return [target]
    if (path / "trajectory.json").is_file():
        meta = json.loads((path / "trajectory.json").read_text())
        forecast = np.stack([read_frame(path / f["path"], grid_size=None)["semantics"] for f in meta["forecast"]])
        dataset = Path(meta["dataset"])
        observed, truth = [forecast[0]], None  # without the dataset: no history, no truth
        extra = {}
        if (dataset / "index.json").is_file():
            index = SceneIndex.load(dataset)
            scene = index.scene(meta["scene"])
            tokens = {f["token"]: t for t, f in enumerate(scene.frames)}

            def frame(t: int) -> np.ndarray:
                return _drawn(index.read_frame(scene, t)["semantics"], index.labels)

            observed = [frame(tokens[token]) for token in meta["observed"]]
            future = [tokens.get(f["token"]) for f in meta["forecast"]]
            truth = [frame(t) for t in future] if None not in future else None
            present = tokens[meta["observed"][-1]]
            extra = {"voxel_size": index.grid["voxel_size"], "lidar2ego": scene.arrays["lidar2ego"][present]}
        target = Path(out) if out else path
        target.mkdir(parents=True, exist_ok=True)
        ground = None if meta["ground_truth"] is None else np.asarray(meta["ground_truth"])
        written = draw_forecast(
            target, np.stack(observed), forecast, truth, planned=np.asarray(meta["planned"]), true_path=ground, **extra
        )
        return [Path(p) for p in written]
    index, s = locate_scene(path)
    scene = index.scenes[s]
    target = Path(out) if out else Path.cwd() / f"{scene.name}-viz"
    target.mkdir(parents=True, exist_ok=True)
    frames = [_drawn(index.read_frame(scene, t)["semantics"], index.labels) for t in range(len(scene))]
    voxel_size = index.grid["voxel_size"]
    scale = max(1, 256 // max(index.grid_size[:2]))
    views = [
        titled(draw_bev(f, voxel_size=voxel_size, scale=scale), f"{scene.name}  t = {t / FRAME_RATE_HZ:g} s")
        for t, f in enumerate(frames)
    ]
    gif = save_gif(views, target / f"{scene.name}.gif")
    sheet = target / f"{scene.name}-frame0.png"
    scene_sheet(frames[0], voxel_size=voxel_size).save(sheet)
    return [gif, sheet]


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
    """The pictures of one forecast (:func:`occworlds.forecast.forecast_scene`); returns their paths."""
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
