"""Real occupancy through the documented path (docs/data.md, "Real data, end to end"): the two shared
Occ3D-nuScenes frames and the shared OpenOcc frame checked, fitted to the bundled model, reconstructed
and drawn; an 11-frame real-shaped sequence with its road off layer 0 forecast from the CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from occworlds.cli import main
from occworlds.data import SceneIndex, SceneRecord, data_occupancy, write_frame
from occworlds.data.geometry import ego_motion, pose_matrix, yaw_matrix
from occworlds.data.index import empty_boxes
from occworlds.data.synthetic.generate import LIDAR2EGO

MODEL = "cascadeocc-tiny.synthetic"
pytestmark = pytest.mark.shared


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> dict[str, Path]:
    """The shared real frames as a user has them: the Occ3D ones indexed where they lie, the OpenOcc one
    converted."""
    root = tmp_path_factory.mktemp("real")
    loose = root / "frames"
    shutil.copytree(shared_path("data", "occ3d_nuscenes_sample"), loose / "scene-a")
    (loose / "scene-b").mkdir()
    shutil.copy(shared_path("data", "occupancy_vis_samples", "occ3d_frame.npz"), loose / "scene-b" / "slope.npz")
    assert main(["data", "index-frames", str(loose), "--out", str(root / "occ3d")]) == 0
    openocc = shared_path("data", "occupancy_vis_samples", "openocc_flow_frame.npz")
    assert main(["data", "convert", str(openocc), str(root / "openocc"), "--from", "openocc"]) == 0
    return {"occ3d": root / "occ3d", "openocc": root / "openocc", "root": root}


@pytest.mark.parametrize("name", ["occ3d", "openocc"])
def test_check_crop_like_the_model_reconstruct_and_draw_real_frames(frames, name, capsys):
    data, fitted = frames[name], frames["root"] / f"{name}-64"
    capsys.readouterr()
    assert main(["data", "check", str(data), "--model", MODEL]) == 0
    out = capsys.readouterr().out
    scheme = "labels OpenOcc (16 = free)" if name == "openocc" else "labels Occ3D-nuScenes (17 = free)"
    assert scheme in out and f"occworlds data crop {data} {data}-fit --like {MODEL}" in out
    assert main(["data", "crop", str(data), str(fitted), "--like", MODEL]) == 0
    captured = capsys.readouterr()
    assert "left out" in captured.out and "% of the occupied voxels in the window's columns" in captured.out
    assert "warning: The crop" in captured.err  # the model's 8 layers (3.2 m) stop below the trees: said
    report = SceneIndex.load(fitted).provenance["crop"]
    assert report["below"] < 0.01 and 0.1 < report["above"] < 0.5  # the ground kept, the tops cut
    assert main(["data", "check", str(fitted), "--model", MODEL]) == 0
    assert f"fits {MODEL}" in capsys.readouterr().out
    assert (
        main(
            ["eval", "--checkpoint", MODEL, "--task", "recon", "--data", str(fitted), "--json", str(fitted / "r.json")]
        )
        == 0
    )
    recon = json.loads((fitted / "r.json").read_text())["reconstruction"]
    road = recon["per_class"][0][11]
    assert recon["iou"][0] > 40 and road > 30  # the road reconstructed where the model expects it
    assert main(["eval", "--checkpoint", MODEL, "--task", "recon", "--data", str(data), "--crop"]) == 0
    assert main(["viz", str(fitted), "--out", str(fitted / "viz")]) == 0
    assert len(list((fitted / "viz").glob("*.png"))) == 1


def test_the_ground_follows_each_column_on_the_sloped_frame(frames, tmp_path):
    import warnings

    from occworlds import from_pretrained
    from occworlds.data.fit import crop_like

    spec = from_pretrained(MODEL).occupancy
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tops of the trees left out: the test above reads that warning
        fitted = crop_like(frames["occ3d"], tmp_path / "fit", spec, progress=False)
        rigid = crop_like(frames["occ3d"], tmp_path / "rigid", spec, align="scene", progress=False)
    # The sloped frame's road spans layers 0..5 of the source, about the ego 1..2.
    road = [index.read_frame(index.scene("scene-b"), 0)["semantics"] == 11 for index in (fitted, rigid)]
    column, scene = (r.sum((0, 1)) / r.sum() for r in road)
    assert column[0] > 0.9  # followed column by column, the road lies on the model's ground layer
    assert scene[0] < 0.5 and rigid.provenance["crop"]["below"] == 0  # shifted rigidly: kept, but off it
    assert data_occupancy(fitted).ground_layer == 0 and fitted.grid["range"] == [-12.8, -12.8, -1.0, 12.8, 12.8, 2.2]
    assert fitted.scene("scene-b").info["crop"]["z_offset_range"][1] >= 2


def _real_sequence(root: Path, frames: int = 11, metres: float = 2.0) -> Path:
    """11 frames of the sloped real Occ3D frame (road at layers 1-2 about the ego) driven through at 4 m/s,
    with nuScenes' poses: what comes into view is free and unobserved."""
    npz = np.load(shared_path("data", "occupancy_vis_samples", "occ3d_frame.npz"))
    step = round(metres / 0.4)
    records, ego2global = [], []
    for t in range(frames):
        moved = {}
        for key in ("semantics", "mask_lidar", "mask_camera"):
            array = npz[key]
            moved[key] = np.full_like(array, 17 if key == "semantics" else 0)
            moved[key][: 200 - step * t] = array[step * t :]
        write_frame(root / "gts" / "drive" / f"t{t:02d}" / "labels.npz", **moved)
        records.append({"token": f"t{t:02d}", "path": f"gts/drive/t{t:02d}/labels.npz", "timestamp": 500_000 * t})
        ego2global.append(pose_matrix([metres * t, 0.0, 0.0], yaw_matrix(0.0)))
    ego2global, lidar2ego = np.stack(ego2global), np.repeat(LIDAR2EGO[None], frames, 0)
    rel_poses, commands = ego_motion(ego2global @ lidar2ego)
    arrays = {"rel_poses": rel_poses, "commands": commands, "ego2global": ego2global, "lidar2ego": lidar2ego}
    SceneIndex(root, [SceneRecord("drive", records, {**arrays, **empty_boxes(frames)})]).save()
    return root


def test_an_11_frame_real_sequence_forecasts_from_the_cli_with_both_reference_rows(tmp_path, capsys):
    data = _real_sequence(tmp_path / "drive")
    args = ["eval", "--checkpoint", MODEL, "--data", str(data), "--crop", "--history", "5"]
    assert main([*args, "--json", str(tmp_path / "eval.json")]) == 0
    out = capsys.readouterr().out
    rows = [line.split(" | ")[0].strip("| ") for line in out.splitlines() if line.startswith("| ")]
    assert rows[:4] == ["Method", "---", "cascadeocc-tiny", "copy-last"] and "copy-warped" in rows
    assert "Windows: 1 from 1 scenes of 5 observed + 6 forecast frames" in out and "planning not scored" in out
    report = json.loads((tmp_path / "eval.json").read_text())
    assert report["planning"] is None and len(report["forecasting"]["iou"]) == 6
    assert [r["name"] for r in report["references"]] == ["copy-last", "copy-warped", "past-motion"]
    assert main([*args[:-2], "--history", "3", "--no-references"]) == 0  # fewer observed frames: two windows
    assert "Windows: 2 from 1 scenes of 3 observed + 6 forecast frames" in capsys.readouterr().out
    assert main(["eval", "--checkpoint", MODEL, "--data", str(data), "--crop", "--task", "plan"]) == 2
    assert "No window of 11 frames (and the 1 frame" in capsys.readouterr().err  # planning needs the next frame
    forecast = ["forecast", "--checkpoint", MODEL, "--scene", str(data), "--crop", "--history", "5"]
    assert main([*forecast, "--out", str(tmp_path / "fc")]) == 0
    trajectory = json.loads((tmp_path / "fc" / "trajectory.json").read_text())
    assert len(trajectory["observed"]) == 5 and trajectory["ground_truth"] is not None
    assert main(["demo", "--scene", str(data), "--crop", "--history", "5", "--out", str(tmp_path / "demo")]) == 0
    assert (tmp_path / "demo" / "drive" / "panel.png").is_file()
