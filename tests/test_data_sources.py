"""Getting a scene index: the Occ3D reader, the safe info converter, the nuScenes table builder."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from occworlds.data import (
    OccupancyFileError,
    SceneIndex,
    SceneIndexError,
    UnsafePickleError,
    build_index,
    convert_infos,
    load_infos,
    read_frame,
    write_frame,
)
from occworlds.data.geometry import ego_motion, pose_matrix, yaw_matrix
from occworlds.data.nuscenes import TABLES

# ---- Occ3D frames ---------------------------------------------------------------------------------


def test_real_occ3d_frame_loads():
    path = shared_path("data", "occ3d_nuscenes_sample", "29796060110c4163b07f06eff4af0753", "labels.npz")
    frame = read_frame(path)
    assert set(frame) == {"semantics", "mask_lidar", "mask_camera"}
    assert all(a.shape == (200, 200, 16) and a.dtype == np.uint8 for a in frame.values())
    assert (frame["semantics"] == 11).any() and frame["semantics"].max() == 17


def _frame(tmp_path: Path, **arrays) -> Path:
    path = tmp_path / "labels.npz"
    base = {k: np.zeros((4, 4, 2), np.uint8) for k in ("mask_lidar", "mask_camera")}
    base["semantics"] = np.full((4, 4, 2), 17, np.uint8)  # free
    np.savez(path, **{**base, **arrays})
    return path


def test_frame_errors_name_the_file_and_the_problem(tmp_path):
    good = _frame(tmp_path)
    assert read_frame(good, grid_size=(4, 4, 2))["semantics"].shape == (4, 4, 2)
    with pytest.raises(OccupancyFileError, match=r"missing\.npz: the occupancy file is missing"):
        read_frame(tmp_path / "missing.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:100])
    with pytest.raises(OccupancyFileError, match=r"truncated\.npz: corrupt or truncated npz"):
        read_frame(truncated, grid_size=(4, 4, 2))
    with pytest.raises(OccupancyFileError, match=r"semantics has shape \(4, 4, 2\), expected \(200, 200, 16\)"):
        read_frame(good)
    bad_ids = _frame(tmp_path, semantics=np.full((4, 4, 2), 18, np.uint8))
    with pytest.raises(OccupancyFileError, match=r"class ids 18\.\.18, outside \[0, 17\] for Occ3D-nuScenes"):
        read_frame(bad_ids, grid_size=(4, 4, 2))
    np.savez(tmp_path / "nokeys.npz", semantics=np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(OccupancyFileError, match=r"lacks \['mask_lidar', 'mask_camera'\]"):
        read_frame(tmp_path / "nokeys.npz", grid_size=(4, 4, 2))
    np.savez(
        tmp_path / "float.npz",
        semantics=np.zeros((4, 4, 2)),
        mask_lidar=np.zeros((4, 4, 2)),
        mask_camera=np.zeros((4, 4, 2)),
    )
    with pytest.raises(OccupancyFileError, match="dtype float64, expected integer labels"):
        read_frame(tmp_path / "float.npz", grid_size=(4, 4, 2))


def test_write_frame_roundtrips(tmp_path):
    sem = np.random.default_rng(0).integers(0, 18, (4, 4, 2)).astype(np.uint8)
    write_frame(tmp_path / "a" / "labels.npz", sem, sem > 5, sem > 9)
    frame = read_frame(tmp_path / "a" / "labels.npz", grid_size=(4, 4, 2))
    assert np.array_equal(frame["semantics"], sem) and np.array_equal(frame["mask_camera"], sem > 9)
    assert not list((tmp_path / "a").glob(".*tmp*"))  # no temporary left behind


# ---- the info converter -----------------------------------------------------------------------------


def test_real_mini_infos_convert_and_match_the_poses(tmp_path):
    pkl = shared_path("data", "nuscenes_mini_infos", "nuscenes_mini_infos_val.pkl")
    poses = json.loads(shared_path("data", "nuscenes_mini_infos", "poses.json").read_text())["frames"]
    convert_infos(pkl, tmp_path)
    index = SceneIndex.load(tmp_path)
    assert [s.name for s in index.scenes] == ["scene-0103", "scene-0916"]
    assert [len(s) for s in index.scenes] == [40, 41]
    frames = [(s, t) for s in index.scenes for t in range(len(s))]
    for (scene, t), ref in zip(frames, poses):
        assert scene.frames[t]["token"] == ref["sample_token"] and scene.name == ref["scene"]
        ego = pose_matrix(ref["ego2global_translation"], ref["ego2global_rotation_wxyz"])
        lidar = pose_matrix(ref["lidar2ego_translation"], ref["lidar2ego_rotation_wxyz"])
        np.testing.assert_allclose(scene.arrays["ego2global"][t], ego, atol=1e-9)
        np.testing.assert_allclose(scene.arrays["lidar2ego"][t], lidar, atol=1e-9)
        assert scene.frames[t]["path"] == f"gts/{ref['occ3d_rel_path'].split('/', 1)[1]}"
    for scene in index.scenes:  # the file's rel_poses and commands equal VAD's rule applied to the poses
        rel, cmd = ego_motion(scene.arrays["ego2global"] @ scene.arrays["lidar2ego"])
        np.testing.assert_allclose(scene.arrays["rel_poses"], rel, atol=1e-5)
        np.testing.assert_array_equal(scene.arrays["commands"], cmd)
    boxes = index.scenes[0].boxes_of(0)
    assert np.bincount(boxes["box_classes"], minlength=8)[[4, 7]].tolist() == [4, 19]  # cars, pedestrians
    # SECOND-format boxes converted back: the file's own gt_agent_lcf_feat has (x, y, yaw, ..., w, l, h).
    lcf = load_infos(pkl)["infos"][0]["gt_agent_lcf_feat"]
    np.testing.assert_allclose(boxes["boxes"][:, [0, 1, 6, 3, 4]], lcf[:, [0, 1, 2, 6, 5]], atol=1e-5)


class Payload:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (Path(self.marker), "the payload ran"))


def test_a_pickle_payload_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned.txt"
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps({"infos": [Payload(str(marker))]}))
    with pytest.raises(UnsafePickleError, match=r"evil\.pkl: refused to load pathlib\.Path"):
        load_infos(evil)
    assert not marker.exists()
    evil.write_bytes(b"cbuiltins\neval\n(S'1'\ntR.")  # a hand-written GLOBAL + REDUCE: eval('1')
    with pytest.raises(UnsafePickleError, match="refused to load builtins.eval"):
        load_infos(evil)
    evil.write_bytes(b"cbuiltins\nbytearray\n(J\x00\x00\x00\x20tR.")  # 23 bytes that allocate 512 MiB
    with pytest.raises(UnsafePickleError, match="refused to load builtins.bytearray"):
        load_infos(evil)


def test_truncated_pickle(tmp_path):
    path = tmp_path / "cut.pkl"
    path.write_bytes(pickle.dumps({"infos": {"a": [1, 2, 3]}})[:10])
    with pytest.raises(ValueError, match=r"cut\.pkl: truncated or corrupt pickle"):
        load_infos(path)


# ---- the nuScenes table builder ------------------------------------------------------------------------


def _quat(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _write_tables(root: Path, frames: int = 8) -> None:
    """One scene: the ego drives along global +y at 5 m/s; a car 10 m ahead in its lane moves at 2 m/s."""
    tables: dict[str, list[dict]] = {k: [] for k in TABLES}
    tables["sensor"] = [{"token": "lidar", "channel": "LIDAR_TOP"}, {"token": "cam", "channel": "CAM_FRONT"}]
    tables["calibrated_sensor"] = [
        {"token": "cs_lidar", "sensor_token": "lidar", "translation": [1.0, 0.0, 1.8], "rotation": _quat(-np.pi / 2)},
        {"token": "cs_cam", "sensor_token": "cam", "translation": [1.5, 0.0, 1.5], "rotation": _quat(0.0)},
    ]
    tables["category"] = [{"token": "c_car", "name": "vehicle.car"}]
    tables["instance"] = [{"token": "i_car", "category_token": "c_car"}]
    for t in range(frames):
        tok = f"s{t}"
        tables["sample"].append(
            {
                "token": tok,
                "timestamp": t * 500_000,
                "prev": f"s{t - 1}" if t else "",
                "next": f"s{t + 1}" if t < frames - 1 else "",
                "scene_token": "sc",
            }
        )
        tables["ego_pose"].append({"token": f"e{t}", "translation": [0.0, 2.5 * t, 0.0], "rotation": _quat(np.pi / 2)})
        tables["sample_data"].append(
            {
                "token": f"d{t}",
                "sample_token": tok,
                "ego_pose_token": f"e{t}",
                "calibrated_sensor_token": "cs_lidar",
                "is_key_frame": True,
            }
        )
        tables["sample_data"].append(
            {
                "token": f"c{t}",
                "sample_token": tok,
                "ego_pose_token": f"e{t}",
                "calibrated_sensor_token": "cs_cam",
                "is_key_frame": True,
            }
        )
        tables["sample_annotation"].append(
            {
                "token": f"a{t}",
                "sample_token": tok,
                "instance_token": "i_car",
                "translation": [0.0, 2.5 * t + 11.0 + 1.0 * t, 0.8],
                "size": [1.9, 4.5, 1.6],
                "rotation": _quat(np.pi / 2),
                "num_lidar_pts": 10,
                "num_radar_pts": 0,
                "next": f"a{t + 1}" if t < frames - 1 else "",
            }
        )
    tables["scene"] = [{"token": "sc", "name": "scene-test", "first_sample_token": "s0"}]
    folder = root / "v1.0-mini"
    folder.mkdir(parents=True)
    for name, rows in tables.items():
        (folder / f"{name}.json").write_text(json.dumps(rows))


def test_build_index_from_nuscenes_tables(tmp_path):
    _write_tables(tmp_path / "nuscenes")
    index = build_index(tmp_path / "nuscenes", tmp_path / "index", version="v1.0-mini", progress=False)
    index = SceneIndex.load(tmp_path / "index")
    (scene,) = index.scenes
    assert scene.name == "scene-test" and len(scene) == 8
    assert scene.frames[3]["path"] == "gts/scene-test/s3/labels.npz"
    # The ego moves 2.5 m forward per frame: in the lidar frame (x right, y forward) that is (0, 2.5).
    np.testing.assert_allclose(scene.arrays["rel_poses"][:-1], [[0.0, 2.5]] * 7, atol=1e-9)
    np.testing.assert_allclose(scene.arrays["rel_poses"][-1], [0.0, 0.0])  # past the end: repeated last pose
    assert (scene.arrays["commands"] == [0, 0, 1]).all()
    box = scene.boxes_of(0)
    # The car is 11 m ahead of the ego origin, 10 m ahead of the lidar, centre 0.8 m up (the lidar is 1.8 m up),
    # heading forward: along the lidar's y axis, yaw pi / 2.
    np.testing.assert_allclose(box["boxes"][0], [0.0, 10.0, -1.0, 4.5, 1.9, 1.6, np.pi / 2], atol=1e-6)
    assert box["box_classes"].tolist() == [4]
    np.testing.assert_allclose(box["box_fut_trajs"][0], [[0.0, 3.5]] * 6, atol=1e-6)  # 2.5 + 1.0 m per step
    assert box["box_fut_masks"][0].tolist() == [1] * 6
    last = scene.boxes_of(6)
    assert last["box_fut_masks"][0].tolist() == [1, 0, 0, 0, 0, 0]


def test_build_index_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="pass the nuScenes dataroot and its version"):
        build_index(tmp_path, tmp_path / "out", version="v1.0-mini")


# ---- the index --------------------------------------------------------------------------------------


def _tiny_index(root: Path, frames: int = 3) -> SceneIndex:
    from occworlds.data.index import SceneRecord, empty_boxes

    poses = np.stack([pose_matrix([0, 2.0 * t, 0], yaw_matrix(np.pi / 2)) for t in range(frames)])
    rel, cmd = ego_motion(poses)
    lidar2ego = np.repeat(np.eye(4)[None], frames, 0)
    arrays = {"rel_poses": rel, "commands": cmd, "ego2global": poses, "lidar2ego": lidar2ego, **empty_boxes(frames)}
    records = [{"token": f"f{t}", "path": f"gts/a/f{t}/labels.npz", "timestamp": t} for t in range(frames)]
    return SceneIndex(root=root, scenes=[SceneRecord("a", records, arrays)])


def test_index_roundtrip_and_errors(tmp_path):
    index = _tiny_index(tmp_path)
    index.save()
    loaded = SceneIndex.load(tmp_path / "index.json")
    assert loaded.scenes[0].frames == index.scenes[0].frames
    np.testing.assert_array_equal(loaded.scenes[0].arrays["rel_poses"], index.scenes[0].arrays["rel_poses"])
    assert len(loaded.missing_files()) == 3
    assert not list(tmp_path.glob(".*tmp*"))
    meta = json.loads((tmp_path / "index.json").read_text())
    (tmp_path / "index.json").write_text(json.dumps({**meta, "version": 99}))
    with pytest.raises(SceneIndexError, match="index version 99, newer than this occworlds reads"):
        SceneIndex.load(tmp_path)
    (tmp_path / "index.json").write_text("{not json")
    with pytest.raises(SceneIndexError, match="not valid JSON"):
        SceneIndex.load(tmp_path)
    with pytest.raises(SceneIndexError, match="No scene index at"):
        SceneIndex.load(tmp_path / "nowhere")
    index.save()
    (tmp_path / "index.npz").unlink()
    with pytest.raises(SceneIndexError, match=r"index\.npz is missing"):
        SceneIndex.load(tmp_path)


def test_index_refuses_nan_and_absurd_poses(tmp_path):
    index = _tiny_index(tmp_path)
    index.scenes[0].arrays["rel_poses"][1, 0] = np.nan
    with pytest.raises(SceneIndexError, match="NaN or inf"):
        index.save()
    index = _tiny_index(tmp_path)
    index.scenes[0].arrays["rel_poses"][1, 1] = 400.0
    with pytest.raises(SceneIndexError, match="ego step of 400.0 m in 0.5 s is absurd"):
        index.save()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda m: [m], r"index\.json is not an occworlds scene index \(format 'list'\)"),
        (lambda m: {k: v for k, v in m.items() if k != "grid"}, r"index\.json lacks \['grid'\]"),
        (lambda m: {**m, "grid": {"size": [8, 8, 2]}}, r"'grid' must hold size, num_classes and free_class"),
        (lambda m: {**m, "scenes": {"a": 1}}, r"'scenes' must be a list, got dict"),
        (lambda m: {**m, "scenes": [{"name": "a"}]}, r"scene 0 must be an object with 'name' and a 'frames' list"),
        (
            lambda m: {**m, "scenes": [{"name": "a", "frames": [{"token": "f0"}]}]},
            r"scene 'a', frame 0 must be an object with 'path' and 'token'",
        ),
    ],
)
def test_a_malformed_index_json_names_the_file_and_the_field(tmp_path, change, message):
    _tiny_index(tmp_path).save()
    meta = json.loads((tmp_path / "index.json").read_text())
    (tmp_path / "index.json").write_text(json.dumps(change(meta)))
    with pytest.raises(SceneIndexError, match=message):
        SceneIndex.load(tmp_path)


def test_index_arrays_that_do_not_fit_name_the_file_and_the_scene(tmp_path):
    index = _tiny_index(tmp_path)
    index.scenes[0].arrays["commands"][1] = [1.0, 1.0, 0.0]
    with pytest.raises(SceneIndexError, match=r"scene 'a': commands must be one-hot .* frame 1 has \[1.0, 1.0, 0.0\]"):
        index.save()
    index = _tiny_index(tmp_path)
    index.save()
    arrays = dict(np.load(tmp_path / "index.npz"))
    arrays["s0/rel_poses"] = arrays["s0/rel_poses"][:2]
    np.savez(tmp_path / "index.npz", **arrays)
    with pytest.raises(SceneIndexError, match=r"index\.npz is not the one index\.json was written with"):
        SceneIndex.load(tmp_path)  # an npz put in place of the index's: the pair is refused as such
    meta = json.loads((tmp_path / "index.json").read_text())
    del meta["npz_sha256"]  # an index written before the pair was checked: its arrays are
    (tmp_path / "index.json").write_text(json.dumps(meta))
    with pytest.raises(
        SceneIndexError, match=r"index\.json: scene 'a': rel_poses must have shape \(3, 2\), got \(2, 2\)"
    ):
        SceneIndex.load(tmp_path)
    index = _tiny_index(tmp_path)
    index.scenes[0].arrays["box_offsets"][-1] = 5
    with pytest.raises(SceneIndexError, match=r"box_offsets must rise from 0 to the number of boxes \(0\)"):
        index.save()


@pytest.mark.parametrize("name", ["../evil", "/tmp/evil", "a/b", "..", ""])
def test_names_that_would_lead_out_of_an_output_folder_are_refused(tmp_path, name):
    index = _tiny_index(tmp_path)
    index.scenes[0].name = name
    with pytest.raises(SceneIndexError, match="is not a plain file name"):
        index.save()
    index = _tiny_index(tmp_path)
    index.save()
    meta = json.loads((tmp_path / "index.json").read_text())
    meta["scenes"][0]["frames"][1]["token"] = name
    (tmp_path / "index.json").write_text(json.dumps(meta))
    with pytest.raises(SceneIndexError, match=r"scene 'a': frame 1's token .* is not a plain file name"):
        SceneIndex.load(tmp_path)


def test_frame_paths_stay_inside_the_index_folder_unless_it_says_otherwise(tmp_path):
    index = _tiny_index(tmp_path)
    index.save()
    meta = json.loads((tmp_path / "index.json").read_text())
    meta["scenes"][0]["frames"][0]["path"] = "../../etc/passwd"
    (tmp_path / "index.json").write_text(json.dumps(meta))
    with pytest.raises(SceneIndexError, match=r"frame 0's path '\.\./\.\./etc/passwd' leads out of the index's folder"):
        SceneIndex.load(tmp_path)
    (tmp_path / "index.json").write_text(json.dumps({**meta, "external_frames": True}))
    loaded = SceneIndex.load(tmp_path)
    assert loaded.frame_path(loaded.scenes[0], 0) == tmp_path / "../../etc/passwd"
    index.scenes[0].frames[1]["path"] = "gts/../gts/a/f1/labels.npz"  # stays inside: fine
    index.save()
    assert SceneIndex.load(tmp_path).external_frames is False
