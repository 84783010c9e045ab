"""Fitting data to a model's grid: centred crops and pads, the road moved to the model's layer, from the CLI too."""

from __future__ import annotations

import numpy as np
import pytest

import occworlds
from occworlds.cli import main
from occworlds.data import (
    OccupancyWindows,
    SceneIndex,
    SceneRecord,
    SynthConfig,
    data_occupancy,
    read_frame,
    synthesize,
    write_frame,
)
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
    out = crop_dataset(data, tmp_path / "small", (32, 32, 4), max_dropped=1, progress=False)
    assert out.grid_size == (32, 32, 4) and out.grid["range"] == pytest.approx([-6.4, -6.4, -1.0, 6.4, 6.4, 0.6])
    for key in ("semantics", "mask_lidar", "mask_camera"):
        assert np.array_equal(frame(out)[key], frame(data)[key][4:36, 4:36, :4])
    assert np.array_equal(out.scenes[0].arrays["rel_poses"], data.scenes[0].arrays["rel_poses"])
    assert data_occupancy(out).ground_layer == data_occupancy(data).ground_layer == 0
    assert len(OccupancyWindows(out, 1, mode="sequential", next_frame=False)) == 3


def test_the_road_moves_to_the_layer_asked_for(data, tmp_path):
    raised = crop_dataset(
        data, tmp_path / "raised", (40, 40, 8), z_offset=-2, max_dropped=1, progress=False
    )  # road at 2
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


def test_the_ground_layer_is_the_lowest_layer_under_enough_of_the_road():
    from occworlds.data.ground import ground_height, ground_layer, road_surface

    slope = np.full((10, 1, 6), 17, np.uint8)
    rising = [0, 0, 1, 1, 1, 1, 1, 2, 2, 2]  # a road on a slope, one layer a column or so
    for x, z in enumerate(rising):
        slope[x, 0, z] = 11
    slope[0, 0, 5] = 11  # a stray road voxel higher up does not move the surface
    surface = road_surface(slope, 11)
    assert surface[:, 0].tolist() == rising
    assert ground_layer([surface]) == 0 and ground_layer([surface], min_share=0.25) == 1
    assert ground_layer([np.full((2, 2), -1)]) is None
    ground = np.full((5, 1, 4), 17, np.uint8)
    ground[0, 0, 1] = 13  # a sidewalk at layer 1, then columns without ground (under a building, say)
    ground[4, 0, 2] = 14
    assert ground_height(ground, [11, 13, 14])[:, 0].tolist() == [1, 1, 1, 2, 2]  # the nearest column's
    assert ground_height(np.full((3, 3, 2), 17), [11]) is None


def test_a_crop_following_the_ground_counts_what_it_leaves_out_and_strict_refuses(data, tmp_path):
    from occworlds.data.crop import CropError

    raised = crop_dataset(
        data, tmp_path / "raised", (40, 40, 8), z_offset=-2, max_dropped=1, progress=False
    )  # road at 2
    with pytest.warns(UserWarning, match=r"leaves out .* more than 5 % \(max_dropped\): .* above its 3 layers"):
        low = crop_dataset(raised, tmp_path / "low", (32, 32, 3), ground_layer=0, progress=False)
    report = low.provenance["crop"]
    assert report["below"] == 0 and report["above"] > 0.05 and set(report["classes"]) <= set(low.labels.class_names)
    assert (frame(low)["semantics"][..., 0] != 17).mean() > 0.9  # the ground on layer 0 under (nearly) every column
    with pytest.raises(CropError, match="leaves out .* drop --strict"):
        crop_dataset(raised, tmp_path / "strict", (32, 32, 3), ground_layer=0, strict=True, progress=False)
    with pytest.raises(ValueError, match="is the source .* would overwrite what it reads"):
        crop_dataset(raised, raised.root, (32, 32, 3), progress=False)


def test_a_crop_carries_the_flow_and_resamples_it_with_the_labels(tmp_path):
    semantics = np.full((8, 8, 4), 17, np.uint8)
    semantics[:, :, 0] = 11
    semantics[2:4, 2:4, 1] = 4  # a car moving at 3 m/s along x
    flow = np.zeros((8, 8, 4, 2), np.float32)
    flow[2:4, 2:4, 1, 0] = 3.0
    ones = np.ones_like(semantics)
    write_frame(tmp_path / "src" / "gts" / "s" / "t0" / "labels.npz", semantics, ones, ones, flow=flow)
    from occworlds.data.formats.base import placeholder_poses

    grid = {**SceneIndex(tmp_path, []).grid, "size": [8, 8, 4], "range": [-1.6, -1.6, -1.0, 1.6, 1.6, 0.6]}
    grid["fields"] = {"flow": {"unit": "m/s", "components": 2}}
    source = SceneIndex(
        tmp_path / "src",
        [SceneRecord("s", [{"token": "t0", "path": "gts/s/t0/labels.npz"}], placeholder_poses(1))],
        grid=grid,
    )
    source.save()
    coarse = crop_dataset(source, tmp_path / "coarse", (4, 4, 2), voxel_size=0.8, progress=False)
    out = coarse.read_frame(coarse.scenes[0], 0, fields=True)
    assert out["semantics"][1, 1, 0] == 4 and out["flow"].shape == (4, 4, 2, 2)
    assert out["flow"][1, 1, 0, 0] == pytest.approx(3.0)  # the motion of the car, not of the road under it


def test_resampling_by_any_factor_takes_the_voxel_under_each_centre():
    from occworlds.data.crop import resample_frame

    semantics = np.arange(10, dtype=np.uint8).reshape(10, 1, 1) % 17  # 10 voxels of 0.5 m = 5 m
    finer = resample_frame({"semantics": semantics}, 0.8)["semantics"]  # to 0.4 m: 12 voxels (4.8 m) fit
    centres = (np.arange(12) + 0.5) * 0.4
    assert finer[:, 0, 0].tolist() == (centres // 0.5).astype(int).tolist()
