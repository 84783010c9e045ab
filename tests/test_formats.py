"""Readers of the public occupancy formats, each on the real sample in ../shared where there is one, and
otherwise on small files written to the format's published layout (the test names its source)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from occworlds.cli import main
from occworlds.data import OccupancyFileError, OccupancyWindows, SceneIndex, SceneRecord, index_frames, write_frame
from occworlds.data.formats import FORMATS, convert_dataset, detect_format, lidar_to_ego_axes, read_source_frame
from occworlds.data.geometry import NUSCENES_LIDAR_AXES, ego_motion, pose_matrix, yaw_matrix
from occworlds.data.index import empty_boxes
from occworlds.data.labels import get_scheme, label_mapping, remap_frame
from occworlds.data.synthetic.generate import LIDAR2EGO

OCC3D, OPENOCC = get_scheme("occ3d-nuscenes"), get_scheme("openocc")
OPENOCC_FRAME = ("data", "occupancy_vis_samples", "openocc_flow_frame.npz")


def _real_occ3d() -> dict[str, np.ndarray]:
    npz = np.load(shared_path("data", "occupancy_vis_samples", "occ3d_frame.npz"))
    return {k: npz[k] for k in npz.files}


def _straight_poses(T: int, metres_per_frame: float = 2.0) -> np.ndarray:
    return np.stack([pose_matrix([metres_per_frame * t, 0.0, 0.0], yaw_matrix(0.0)) for t in range(T)])


# ---- OpenOcc: the real sample ----------------------------------------------------------------------------


@pytest.mark.shared
def test_openocc_keeps_its_labels_and_flow_and_says_it_has_no_masks_or_poses(tmp_path, capsys):
    source = shared_path(*OPENOCC_FRAME)
    assert detect_format(source).name == "openocc"
    index = convert_dataset(source, tmp_path / "oo", progress=False)
    raw = np.load(source)
    frame = index.read_frame(index.scenes[0], 0, fields=True)
    assert index.labels is OPENOCC and index.grid["masks"] == [] and not index.poses
    assert np.array_equal(frame["semantics"], raw["semantics"])
    assert np.array_equal(frame["flow"], raw["flow"]) and index.grid["fields"]["flow"]["components"] == 2
    assert index.provenance["convert"]["poses"] == "none in the files"
    mapped = convert_dataset(source, tmp_path / "occ3d", fmt="openocc", labels="occ3d-nuscenes", progress=False)
    expected = label_mapping(OPENOCC, OCC3D)[raw["semantics"]]
    assert mapped.labels is OCC3D and np.array_equal(mapped.read_frame(mapped.scenes[0], 0)["semantics"], expected)
    args = ["eval", "--checkpoint", "cascadeocc-tiny.synthetic", "--task", "recon", "--data", str(mapped.root)]
    assert main([*args, "--crop", "--mask", "camera"]) == 2  # OpenOcc's files have no camera mask to score inside
    assert "carry no camera mask (openocc's files have none" in capsys.readouterr().err


@pytest.mark.shared
def test_converting_an_occ3d_frame_as_openocc_is_refused_naming_both(tmp_path):
    with pytest.raises(OccupancyFileError, match=r"looks like Occ3D-nuScenes .* not OpenOcc .*read as OpenOcc"):
        convert_dataset(shared_path("data", "occupancy_vis_samples", "occ3d_frame.npz"), tmp_path, fmt="openocc")


# ---- Occ3D-Waymo: files written to the Occ3D README's layout ---------------------------------------------


def _waymo_folder(root: Path, frames: int = 10) -> Path:
    """``<sequence>/<frame>_04.npz`` with voxel_label (free stored as 23), origin_voxel_state,
    final_voxel_state and infov, as the Occ3D README describes Occ3D-Waymo; made from the real Occ3D frame
    mapped onto Waymo's classes."""
    waymo = get_scheme("occ3d-waymo")
    semantics = remap_frame({"semantics": _real_occ3d()["semantics"]}, OCC3D, waymo)[0]["semantics"]
    stored = np.where(semantics == waymo.free, 23, semantics).astype(np.uint8)
    rng = np.random.default_rng(0)
    sequence = root / "validation" / "042"
    sequence.mkdir(parents=True)
    in_view = np.zeros(stored.shape, np.uint8)
    in_view[100:] = 1  # the five cameras look ahead: x > 0
    for t in range(frames):
        np.savez_compressed(
            sequence / f"{t:03d}_04.npz",
            voxel_label=stored,
            origin_voxel_state=(rng.random(stored.shape) < 0.5).astype(np.uint8),
            final_voxel_state=(rng.random(stored.shape) < 0.5).astype(np.uint8),
            infov=in_view,
        )
        np.savez(sequence / f"{t:03d}.npz", voxel_label=np.zeros((16, 16, 4), np.uint8))  # the 0.1 m files: not read
    return root / "validation"


@pytest.mark.shared
def test_occ3d_waymo_comes_to_2_hz_with_its_free_id_and_the_cameras_field_of_view(tmp_path):
    source = _waymo_folder(tmp_path / "waymo")
    assert detect_format(source).name == "occ3d-waymo"
    index = convert_dataset(source, tmp_path / "out", progress=False)
    scene = index.scenes[0]
    assert [f["token"] for f in scene.frames] == ["042_000", "042_005"] and index.frame_rate_hz == 2.0
    assert [f["timestamp"] for f in scene.frames] == [0, 500_000]  # frames 0.1 s apart, every fifth kept
    frame = index.read_frame(scene, 0)
    raw = np.load(source / "042" / "000_04.npz")
    assert np.array_equal(frame["semantics"] == 15, raw["voxel_label"] == 23)
    assert not frame["mask_camera"][:100].any()  # behind the ego, outside the cameras' field of view
    assert np.array_equal(frame["mask_camera"][100:], raw["final_voxel_state"][100:])
    assert index.labels.name == "occ3d-waymo" and not index.poses
    assert (
        main(["data", "convert", str(source), str(tmp_path / "every"), "--stride", "1", "--labels", "occ3d-nuscenes"])
        == 0
    )
    assert len(SceneIndex.load(tmp_path / "every").scenes[0]) == 10


# ---- UniOcc: files written to its README (tasl-lab/UniOcc) ---------------------------------------------


def _uniocc_folder(root: Path, steps: int = 12) -> Path:
    """``<dataset>/<scene>/<step>.npz`` with occ_label (free 10), occ_mask_camera, occ_flow_forward (voxels
    per frame), ego_to_world_transformation, and the pickled cameras and annotations that must never load."""
    uniocc = get_scheme("uniocc")
    semantics = remap_frame({"semantics": _real_occ3d()["semantics"]}, OCC3D, uniocc)[0]["semantics"]
    folder = root / "NuScenes-via-Occ3D-2Hz-mini" / "scene-0061"
    folder.mkdir(parents=True)
    flow = np.zeros((*semantics.shape, 3), np.float32)
    flow[semantics == uniocc.class_names.index("car"), 0] = 2.5  # cars move 2.5 voxels a frame along x
    for step, pose in zip(range(1, steps + 1), _straight_poses(steps)):
        np.savez(
            folder / f"{step}.npz",
            occ_label=semantics,
            occ_mask_camera=_real_occ3d()["mask_camera"],
            occ_flow_forward=flow,
            ego_to_world_transformation=pose,
            annotations=np.array([{"token": "x", "category_id": 1}], dtype=object),  # a pickle
        )
    return root / "NuScenes-via-Occ3D-2Hz-mini"


@pytest.mark.shared
def test_uniocc_brings_its_poses_and_flow_in_step_order_without_unpickling(tmp_path):
    source = _uniocc_folder(tmp_path / "uniocc")
    index = convert_dataset(source, tmp_path / "out", progress=False)
    scene = index.scenes[0]
    assert [f["token"] for f in scene.frames] == [str(s) for s in range(1, 13)]  # 1, 2, ..., 10 (not 1, 10, 11)
    assert index.poses and index.frame_rate_hz == 2.0 and index.labels.name == "uniocc"
    # 2 m forward a frame: in the lidar frame (x right, y forward) the step is (0, 2), the command straight.
    np.testing.assert_allclose(scene.arrays["rel_poses"][:-1], [[0.0, 2.0]] * 11, atol=1e-6)
    assert (scene.arrays["commands"][:, 2] == 1).all()
    flow = index.read_frame(scene, 0, fields=True)["flow"]
    assert flow.shape == (200, 200, 16, 3) and np.isclose(flow[..., 0].max(), 2.5 * 0.4 * 2)  # m/s
    assert index.grid["masks"] == ["camera"]
    windows = OccupancyWindows(index, 11, mode="sequential")
    assert len(windows) == 1  # 12 frames: one forecasting window with its next frame


# ---- SurroundOcc: sparse lists in the lidar frame (SurroundOcc's data/nuscenes_occ/samples) --------------


def _sparse(semantics: np.ndarray, order: tuple[int, int, int], free: int = 0, noise: int = 5) -> np.ndarray:
    """The occupied voxels of a lidar-axes grid as (N, 4) rows in `order` of the axes, with a few noise rows."""
    index = np.argwhere(semantics != free)
    rows = np.concatenate([index[:, list(order)], semantics[tuple(index.T)][:, None]], 1)
    rows[:noise, 3] = 0  # label 0 in a list is noise
    return rows.astype(np.float32)  # SurroundOcc's files hold floats


def _surroundocc_grid() -> np.ndarray:
    """A 200 x 200 x 16 grid of 0.5 m on lidar axes: a road, a car 10 m to the right of the lidar."""
    grid = np.zeros((200, 200, 16), np.int64)
    grid[:, :, 6] = 11  # the road, 1.84 m under the lidar
    grid[119:123, 98:102, 7:9] = 4  # x = +10 m (right), y = 0
    return grid


def test_surroundocc_turns_its_lidar_grid_onto_ego_axes_splits_logs_and_takes_poses(tmp_path):
    samples = tmp_path / "nuscenes_occ" / "samples"
    samples.mkdir(parents=True)
    grid = _surroundocc_grid()
    stamps = [1_533_151_603_547_590 + 500_000 * t for t in range(4)] + [1_533_151_700_000_000]  # a gap: 2 scenes
    for stamp in stamps:
        np.save(samples / f"n008-2018-08-01-15-16-36-0400__LIDAR_TOP__{stamp}.pcd.bin.npy", _sparse(grid, (0, 1, 2)))
    assert detect_format(samples).name == "surroundocc"
    index = convert_dataset(samples, tmp_path / "out", progress=False)
    assert [len(s) for s in index.scenes] == [4, 1] and index.grid["origin"] == "lidar"
    frame = index.read_frame(index.scenes[0], 0)
    car = np.argwhere(frame["semantics"] == 4)
    # Ego axes: x forward, y left. The car 10 m to the right lies at y = -10 m: indices 78..81 of 200 (0.5 m).
    assert set(car[:, 1]) == {77, 78, 79, 80} and set(car[:, 0]) == {98, 99, 100, 101}
    assert (frame["mask_camera"] == 0).sum() == 5 and (frame["semantics"][frame["mask_camera"] == 0] == 0).all()
    # Poses from an index of the same frames, matched by lidar timestamp; the grid's frame is the lidar's.
    T = 4
    ego2global, lidar2ego = _straight_poses(T), np.repeat(LIDAR2EGO[None], T, 0)
    rel_poses, commands = ego_motion(ego2global @ lidar2ego)
    frames = [{"token": f"sample{t}", "path": "x", "timestamp": stamps[t]} for t in range(T)]
    arrays = {"rel_poses": rel_poses, "commands": commands, "ego2global": ego2global, "lidar2ego": lidar2ego}
    poses = SceneIndex(tmp_path / "poses", [SceneRecord("scene-0103", frames, {**arrays, **empty_boxes(T)})])
    posed = convert_dataset(samples, tmp_path / "posed", poses_from=poses, progress=False)
    scene = posed.scene("scene-0103")
    assert posed.poses and len(posed.scenes) == 1 and scene.frames[0]["token"].endswith(str(stamps[0]))
    np.testing.assert_allclose(scene.arrays["rel_poses"], rel_poses)  # the lidar's steps, unchanged
    grid_origin = scene.arrays["ego2global"][0][:3, 3]
    np.testing.assert_allclose(grid_origin, (ego2global[0] @ lidar2ego[0])[:3, 3])  # at the lidar
    np.testing.assert_allclose(scene.arrays["lidar2ego"][0], NUSCENES_LIDAR_AXES)
    assert len(posed.provenance["convert"]["unmatched_frames"]) == 1  # the frame of the other log


def test_a_sparse_file_of_the_wrong_shape_or_extent_is_refused_by_name(tmp_path):
    np.save(tmp_path / "three.npy", np.zeros((4, 3)))
    with pytest.raises(OccupancyFileError, match=r"three\.npy: a sparse frame is an \(N, 4\) array"):
        FORMATS["surroundocc"].read(tmp_path / "three.npy")
    np.save(tmp_path / "outside.npy", np.array([[250, 0, 0, 4]]))
    with pytest.raises(OccupancyFileError, match=r"outside\.npy: voxel indices span .* outside the grid"):
        FORMATS["surroundocc"].read(tmp_path / "outside.npy")


def test_a_frame_of_another_grid_than_its_format_is_refused_by_name(tmp_path):
    semantics = np.full((100, 100, 8), 16, np.int32)  # OpenOcc's labels on a grid that is not OpenOcc's
    semantics[..., 0] = 10
    np.savez(tmp_path / "small.npz", semantics=semantics)
    with pytest.raises(
        OccupancyFileError, match=r"small\.npz: a grid of \(100, 100, 8\), where OpenOcc's is \(200, 200, 16\)"
    ):
        convert_dataset(tmp_path / "small.npz", tmp_path / "out", fmt="openocc", progress=False)


def test_lidar_to_ego_axes_is_a_quarter_turn():
    grid = np.zeros((4, 4, 1), int)
    grid[3, 2, 0] = 1  # lidar x > 0 (right), y just forward of the centre
    turned = lidar_to_ego_axes(grid)
    assert np.argwhere(turned)[0].tolist() == [2, 0, 0]  # ego x just forward, y < 0 (right)


# ---- OpenOccupancy: scene_<token>/occupancy/<lidar token>.npy (OpenOccupancy's nuScenes-Occupancy) --------


def test_openoccupancy_reads_z_y_x_rows_and_takes_its_order_from_the_poses(tmp_path):
    folder = tmp_path / "nuScenes-Occupancy" / "scene_abc" / "occupancy"
    folder.mkdir(parents=True)
    grid = np.zeros((512, 512, 40), np.int64)
    grid[:, :, 15] = 11
    grid[300, 256, 16:18] = 7  # a pedestrian 8.8 m to the right
    lidar_tokens = ["ff01", "aa02", "cc03"]  # file-name order is not time order
    for token in lidar_tokens:
        np.save(folder / f"{token}.npy", _sparse(grid, (2, 1, 0)))
    assert detect_format(folder).name == "openoccupancy"
    bare = convert_dataset(tmp_path / "nuScenes-Occupancy", tmp_path / "bare", progress=False)
    assert [f["token"] for f in bare.scenes[0].frames] == ["aa02", "cc03", "ff01"] and not bare.poses
    frame = bare.read_frame(bare.scenes[0], 0)
    assert frame["semantics"].shape == (512, 512, 40) and np.argwhere(frame["semantics"] == 7)[0, :2].tolist() == [
        256,
        211,
    ]
    T = 3
    ego2global, lidar2ego = _straight_poses(T), np.repeat(LIDAR2EGO[None], T, 0)
    rel_poses, commands = ego_motion(ego2global @ lidar2ego)
    frames = [{"token": f"s{t}", "lidar_token": lidar_tokens[t], "path": "x", "timestamp": t} for t in range(T)]
    arrays = {"rel_poses": rel_poses, "commands": commands, "ego2global": ego2global, "lidar2ego": lidar2ego}
    poses = SceneIndex(tmp_path / "poses", [SceneRecord("scene-0001", frames, {**arrays, **empty_boxes(T)})])
    posed = convert_dataset(tmp_path / "nuScenes-Occupancy", tmp_path / "posed", poses_from=poses, progress=False)
    assert [f["token"] for f in posed.scenes[0].frames] == lidar_tokens  # in time order


# ---- one frame of any format: check and pictures ---------------------------------------------------------


@pytest.mark.shared
def test_check_and_viz_read_a_loose_frame_of_any_format(tmp_path, capsys):
    source = shared_path(*OPENOCC_FRAME)
    arrays, fmt, scheme = read_source_frame(source)
    assert fmt.name == "openocc" and scheme is OPENOCC and "flow" in arrays
    assert main(["data", "check", str(source)]) == 0
    out = capsys.readouterr().out
    assert "a valid OpenOcc frame" in out and "labels OpenOcc (16 = free), with flow" in out
    assert f"occworlds data convert {source} DATASET --from openocc" in out
    assert main(["data", "check", str(source), "--labels", "occ3d-nuscenes"]) == 2
    assert "not Occ3D-nuScenes (17 = free)" in capsys.readouterr().err
    assert main(["viz", str(source), "--out", str(tmp_path / "frame.png")]) == 0
    from PIL import Image

    from occworlds.viz.bev import bev_classes

    drawn = bev_classes(remap_frame({"semantics": arrays["semantics"]}, OPENOCC, OCC3D)[0]["semantics"])
    shares = np.bincount(drawn.reshape(-1), minlength=18) / drawn.size
    assert shares[16] < 0.5 and shares[11] > 0.1  # vegetation where it is, the road below: not all green
    assert Image.open(tmp_path / "frame.png").size[0] > 400


def test_index_frames_sends_a_foreign_frame_to_convert(tmp_path):
    folder = tmp_path / "openocc" / "scene"
    folder.mkdir(parents=True)
    semantics = np.full((8, 8, 3), 16, np.int32)  # OpenOcc: 16 = free
    semantics[:, :, 0] = 10
    np.savez(folder / "tok.npz", semantics=semantics)
    both = r"a frame of OpenOcc \(labels OpenOcc \(16 = free\)\), not of Occ3D-nuScenes \(17 = free\)"
    with pytest.raises(ValueError, match=both + ".*--from openocc"):
        index_frames(tmp_path / "openocc")
    write_frame(folder / "tok.npz", np.full((8, 8, 3), 17), np.ones((8, 8, 3)), np.ones((8, 8, 3)))
    assert detect_format(folder).name == "occ3d-nuscenes"
