"""Fitting data to a model's grid: centred crops and pads, the road moved to the model's layer, from the CLI too."""

from __future__ import annotations

import numpy as np
import pytest

import occworlds
from occworlds.cli import main
from occworlds.data import OccupancyWindows, SceneIndex, SynthConfig, data_occupancy, read_frame, synthesize
from occworlds.data.crop import crop_dataset, crop_frame


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("crop") / "src"
    return synthesize(root, 1, config=SynthConfig(grid_size=(40, 40, 8), frames=3), progress=False)


def frame(index: SceneIndex, t: int = 0) -> dict[str, np.ndarray]:
    return read_frame(index.frame_path(index.scenes[0], t), grid_size=index.grid_size)


def test_a_crop_is_the_centre_of_every_array_and_a_pad_is_free_and_unobserved():
    arrays = {k: np.arange(6 * 4 * 2, dtype=np.uint8).reshape(6, 4, 2) % 17 for k in ("semantics", "mask_lidar")}
    cropped = crop_frame(arrays, (2, 2, 1), z_offset=1)
    assert np.array_equal(cropped["semantics"], arrays["semantics"][2:4, 1:3, 1:2])
    padded = crop_frame(arrays, (8, 4, 3), z_offset=-1)
    assert np.array_equal(padded["semantics"][1:7, :, 1:3], arrays["semantics"])
    assert (padded["semantics"][0] == 17).all() and (padded["semantics"][:, :, 0] == 17).all()
    assert (padded["mask_lidar"][0] == 0).all()


def test_crop_dataset_keeps_poses_and_records_the_new_grid_and_ground(data, tmp_path):
    out = crop_dataset(data, tmp_path / "small", (32, 32, 4), progress=False)
    assert out.grid_size == (32, 32, 4) and out.grid["range"] == pytest.approx([-6.4, -6.4, -1.0, 6.4, 6.4, 0.6])
    for key in ("semantics", "mask_lidar", "mask_camera"):
        assert np.array_equal(frame(out)[key], frame(data)[key][4:36, 4:36, :4])
    assert np.array_equal(out.scenes[0].arrays["rel_poses"], data.scenes[0].arrays["rel_poses"])
    assert data_occupancy(out).ground_layer == data_occupancy(data).ground_layer == 0
    assert len(OccupancyWindows(out, 1, mode="sequential", next_frame=False)) == 3


def test_the_road_moves_to_the_layer_asked_for(data, tmp_path):
    raised = crop_dataset(data, tmp_path / "raised", (40, 40, 8), z_offset=-2, progress=False)  # road at 2
    assert data_occupancy(raised).ground_layer == 2
    back = crop_dataset(raised, tmp_path / "back", (40, 40, 8), ground_layer=0, progress=False)
    assert np.array_equal(frame(back)["semantics"][..., :6], frame(data)["semantics"][..., :6])
    with pytest.raises(ValueError, match="z_offset or ground_layer, not both"):
        crop_dataset(data, tmp_path / "x", (8, 8, 2), z_offset=1, ground_layer=0)


def test_cli_crops_like_a_model_checks_the_ground_and_evaluates_cropped(data, tmp_path, capsys):
    raised = crop_dataset(data, tmp_path / "raised", (72, 72, 10), z_offset=-2, progress=False)
    assert main(["data", "check", str(raised.root), "--model", "cascadeocc-tiny.synthetic"]) == 0
    out = capsys.readouterr().out
    assert "road surface at layer 2" in out and "grid (72, 72, 10) instead of (64, 64, 8)" in out
    assert "the road at layer 2 instead of 0" in out
    fix = f"occworlds data crop {raised.root} {raised.root}-fit --like cascadeocc-tiny.synthetic"
    assert f"to fit it (labels, voxels, grid and road layer at once): {fix}" in out
    assert main(fix.split()[1:]) == 0  # the advice is a command that works ...
    fitted = SceneIndex.load(f"{raised.root}-fit")
    assert fitted.grid_size == (64, 64, 8) and data_occupancy(fitted).ground_layer == 0
    assert fitted.grid["range"] == [-12.8, -12.8, -1.0, 12.8, 12.8, 2.2]  # the model's: heights from the road
    model = occworlds.from_pretrained("cascadeocc-tiny.synthetic")
    model.occupancy.check_fits(data_occupancy(fitted), "the cropped data")  # fits: no error, no warning
    capsys.readouterr()
    assert main(["data", "check", str(fitted.root), "--model", "cascadeocc-tiny.synthetic"]) == 0
    assert "fits cascadeocc-tiny.synthetic" in capsys.readouterr().out  # ... after which the data fits
    args = ["eval", "--checkpoint", "cascadeocc-tiny.synthetic", "--task", "recon", "--data", str(raised.root)]
    assert main(args) == 2
    assert "does not fit this model" in capsys.readouterr().err
    assert main([*args, "--crop"]) == 0
    assert "IoU" in capsys.readouterr().out


def test_data_check_validates_a_single_frame(data, capsys):
    path = data.frame_path(data.scenes[0], 0)
    assert main(["data", "check", str(path)]) == 0
    out = capsys.readouterr().out
    assert "a valid Occ3D-nuScenes frame, 40 x 40 x 8 voxels of 0.4 m, labels Occ3D-nuScenes (17 = free)" in out
    assert "road surface at layer 0" in out
    assert "driveable_surface" in out and "not valid JSON" not in out


def test_bare_frames_index_for_reconstruction_and_refuse_forecasting(data, tmp_path, capsys):
    import shutil

    import torch

    from occworlds.evaluation import evaluate_forecasting, evaluate_reconstruction

    loose = tmp_path / "frames"
    for t in range(3):  # bare frames, as a user copies them out of Occ3D: <scene>/<token>/labels.npz
        target = loose / "drive" / f"token{t}" / "labels.npz"
        target.parent.mkdir(parents=True)
        shutil.copy(data.frame_path(data.scenes[0], t), target)
    assert main(["data", "index-frames", str(loose)]) == 0
    assert "1 scenes, 3 frames of 40 x 40 x 8, without ego poses" in capsys.readouterr().out
    index = SceneIndex.load(loose)
    assert not index.poses and [f["token"] for f in index.scenes[0].frames] == ["token0", "token1", "token2"]
    tokenizer = occworlds.build("tokenizer", {"type": "vqvae", "grid_size": [40, 40, 8], "base_channels": 16})
    with torch.no_grad():
        report = evaluate_reconstruction(tokenizer, OccupancyWindows(index, 1, next_frame=False), progress=False)
        source = OccupancyWindows(data, 1, next_frame=False)
        same = evaluate_reconstruction(tokenizer, source, progress=False)
    assert report.reconstruction == same.reconstruction  # the same frames, read through the poseless index
    model = occworlds.build_model("occworld-tiny", tokenizer={"grid_size": [40, 40, 8]})
    with pytest.raises(ValueError, match="indexed without ego poses .* forecasting and planning needs them"):
        evaluate_forecasting(model, OccupancyWindows(index, 1, next_frame=False), history=1, steps=0)


def test_the_demo_runs_on_a_dataset_of_another_grid_with_crop(tmp_path, capsys):
    big = synthesize(tmp_path / "big", 1, config=SynthConfig(grid_size=(72, 72, 8), frames=12), progress=False)
    assert main(["demo", "--scene", str(big.root), "--out", str(tmp_path / "demo")]) == 2
    assert "does not fit this model" in capsys.readouterr().err
    assert main(["demo", "--scene", str(big.root), "--crop", "--out", str(tmp_path / "demo")]) == 0
    captured = capsys.readouterr()
    assert "copy-warped" in captured.out and (tmp_path / "demo" / big.scenes[0].name / "panel.png").is_file()
    assert "forecasting 6 frames of" in captured.err and "drawing" in captured.err  # no silent phase


def test_resampling_by_a_whole_factor_keeps_occupied_blocks_and_the_road(data, tmp_path):
    from occworlds.data.crop import resample_frame

    semantics = np.full((4, 4, 2), 17, np.uint8)
    semantics[0, 0, 0] = 4  # one car voxel in an otherwise free block: the block is a car
    semantics[2:4, 2:4, :] = 11
    masks = np.zeros_like(semantics)
    masks[0, 0, 0] = 1
    coarse = resample_frame({"semantics": semantics, "mask_camera": masks}, 2.0)
    assert coarse["semantics"][:, :, 0].tolist() == [[4, 17], [17, 11]] and coarse["mask_camera"][0, 0, 0] == 1
    fine = resample_frame({"semantics": coarse["semantics"]}, 0.5)["semantics"]
    assert fine.shape == (4, 4, 2) and (fine[2:, 2:] == 11).all()
    # Any other factor: each new voxel takes the source voxel under its centre (here 4 -> 2 voxels of 1.5).
    nearest = resample_frame({"semantics": semantics}, 1.5)["semantics"]
    assert nearest.shape == (2, 2, 1) and nearest[:, :, 0].tolist() == [[4, 17], [17, 11]]
    out = crop_dataset(data, tmp_path / "coarse", (20, 20, 4), voxel_size=0.8, progress=False)
    assert out.grid["voxel_size"] == pytest.approx(0.8) and out.grid["range"] == pytest.approx([-8, -8, -1, 8, 8, 2.2])
    assert data_occupancy(out).ground_layer == 0
