"""Windows of frames: random and sequential, the decoded cache, bad frames, DataLoader workers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from occworlds.data import FrameCache, OccupancyFileError, OccupancyWindows, SceneIndex, collate_windows, read_frame
from occworlds.data.geometry import ego_motion
from occworlds.data.index import SceneRecord, empty_boxes


def test_sequential_windows_cover_every_start_with_a_next_frame(synthetic):
    data = OccupancyWindows(synthetic, 11, mode="sequential")
    assert len(data) == sum(len(s) - 11 for s in synthetic.scenes)
    frames = OccupancyWindows(synthetic, 1, mode="sequential", next_frame=False)
    assert len(frames) == sum(len(s) for s in synthetic.scenes)
    item = data[3]
    scene = synthetic.scenes[0]
    assert item["scene"] == scene.name and item["start"] == 3
    assert item["occ"].shape == (11, 100, 100, 8) and item["occ"].dtype == torch.uint8
    assert item["mask_camera"].dtype == torch.bool
    np.testing.assert_array_equal(item["rel_poses"].numpy(), scene.arrays["rel_poses"][3:14])
    np.testing.assert_array_equal(item["commands"].numpy(), scene.arrays["commands"][3:14])
    frame = read_frame(synthetic.frame_path(scene, 5), grid_size=(100, 100, 8))
    np.testing.assert_array_equal(item["occ"][2].numpy(), frame["semantics"])
    boxes = scene.boxes_of(5)
    count = len(boxes["boxes"])
    assert item["agents"]["valid"][2].sum() == count
    np.testing.assert_array_equal(item["agents"]["boxes"][2, :count].numpy(), boxes["boxes"])
    np.testing.assert_allclose(item["ego_future"][0].numpy(), _future(scene, 3), atol=1e-5)
    assert item["ego_future_valid"].all()


def _future(scene, t: int) -> np.ndarray:
    """The lidar origins of frames t+1 .. t+6 in frame t's lidar frame, one matrix product at a time."""
    pose = scene.arrays["ego2global"] @ scene.arrays["lidar2ego"]
    return np.stack([(np.linalg.inv(pose[t]) @ pose[t + k])[:2, 3] for k in range(1, 7)])


def _straight_scenes(*lengths: int) -> SceneIndex:
    """Scenes of the given lengths, driving 4 m per frame; no frame files (windows never read them)."""
    scenes = []
    for n, length in enumerate(lengths):
        poses = np.tile(np.eye(4), (length, 1, 1))
        poses[:, 0, 3] = 4.0 * np.arange(length)
        rel_poses, commands = ego_motion(poses)
        arrays = {"rel_poses": rel_poses, "commands": commands, "ego2global": poses, **empty_boxes(length)}
        arrays["lidar2ego"] = np.tile(np.eye(4), (length, 1, 1))
        frames = [{"token": f"{n}-{t}", "path": f"gts/{n}/{t}.npz", "timestamp": t} for t in range(length)]
        scenes.append(SceneRecord(f"scene-{n}", frames, arrays))
    return SceneIndex(root=Path("nowhere"), scenes=scenes)


def test_window_starts_by_hand_on_scenes_of_40_and_41_frames():
    index = _straight_scenes(40, 41)
    # OccWorld's traverse (return_len 12, offset 0): scene_lens = l - 12 windows, starts range(l - 12).
    occworld = OccupancyWindows(index, 11, mode="sequential", occworld_windows=True)
    assert occworld.windows == [(0, t) for t in range(28)] + [(1, t) for t in range(29)]
    assert len(occworld) == 57
    # Ours: every start whose 11 frames and the next one exist: 0 .. l - 12, one window more per scene.
    default = OccupancyWindows(index, 11, mode="sequential")
    assert default.windows == [(0, t) for t in range(29)] + [(1, t) for t in range(30)]
    # Training windows (OccWorld's randint(0, l - return_len + 1)) may end with the scene.
    assert OccupancyWindows(index, 11).starts == [(0, list(range(30))), (1, list(range(31)))]
    # Scene 0's last window, frames 28 .. 38: every step is a real one, the target from its frame 5 whole.
    np.testing.assert_allclose(np.linalg.norm(index.scenes[0].arrays["rel_poses"][28:39], axis=-1), 4.0)
    assert default.ego_future[0][1][28 + 5].all()
    with pytest.raises(ValueError, match="and the 1 frame"):
        OccupancyWindows(_straight_scenes(11), 11, mode="sequential")
    # A scene too short for any window is left out, and said so (the reports list it).
    windows = OccupancyWindows(_straight_scenes(40, 11), 11, mode="sequential")
    assert windows.dropped == [("scene-1", "11 frames, a window needs 12")] and len(windows.starts) == 1
    from occworlds.metrics import EvaluationReport

    notes = {"windows": 29, "scenes": 1, "dropped_scenes": dict(windows.dropped)}
    assert EvaluationReport(notes=notes).protocol() == (
        "Windows: 29 from 1 scenes (every window with its next frame); planning target: occworld (OccWorld's "
        "unrotated sum of steps). Left out 1 scene(s) without a window: scene-1 (11 frames, a window needs 12)."
    )


def test_random_windows_are_reproducible_per_seed_and_epoch(synthetic):
    data = OccupancyWindows(synthetic, 16, draws_per_scene=5, seed=1)
    assert len(data) == 5 * len(synthetic.scenes)
    first = [data.window_of(i) for i in range(len(data))]
    assert [s for s, _ in first] == [i % len(synthetic.scenes) for i in range(len(data))]
    assert all(0 <= t <= len(synthetic.scenes[s]) - 16 for s, t in first)
    assert first == [OccupancyWindows(synthetic, 16, seed=1).window_of(i) for i in range(len(data))]
    data.set_epoch(1)
    assert [data.window_of(i) for i in range(len(data))] != first


def test_cache_reads_what_npz_reads_and_refreshes(synthetic, tmp_path):
    plain = OccupancyWindows(synthetic, 4, mode="sequential")
    cached = OccupancyWindows(synthetic, 4, mode="sequential", cache=tmp_path / "cache")
    for i in (0, 17, len(plain) - 1):
        a, b = plain[i], cached[i]
        for key in ("occ", "mask_lidar", "mask_camera", "rel_poses"):
            assert torch.equal(a[key], b[key]), key
    manifest = (tmp_path / "cache" / "manifest.json").read_text()
    FrameCache(synthetic, tmp_path / "cache", progress=False)  # nothing changed: nothing rebuilt
    assert (tmp_path / "cache" / "manifest.json").read_text() == manifest


def test_two_caches_fill_one_folder_at_once(synthetic, tmp_path):
    """Two trainings may build one cache together (reproduce.py --jobs): each writes its own temporary
    files, so neither renames the other's away."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        caches = list(pool.map(lambda _: FrameCache(synthetic, tmp_path / "cache", progress=False), range(2)))
    assert not list((tmp_path / "cache").glob(".*.tmp.npy"))
    plain = OccupancyWindows(synthetic, 4, mode="sequential")
    for cache in caches:
        frames = cache.read(1, 3, 7)
        assert torch.equal(torch.from_numpy(frames["semantics"]).long(), plain[plain.windows.index((1, 3))]["occ"])


def test_bad_frames_raise_or_are_skipped(synthetic, tmp_path):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(synthetic.root, root)
    index = SceneIndex.load(root)
    broken = index.frame_path(index.scenes[1], 10)
    broken.write_bytes(broken.read_bytes()[:200])  # truncated
    data = OccupancyWindows(index, 11, mode="sequential")
    bad_item = next(i for i, (s, t) in enumerate(data.windows) if s == 1 and t <= 10 < t + 11)
    with pytest.raises(OccupancyFileError, match=f"{broken.name}: corrupt or truncated npz"):
        data[bad_item]
    with pytest.raises(OccupancyFileError, match=f"{broken.name}: corrupt or truncated npz"):
        FrameCache(index, tmp_path / "refused", progress=False)
    assert not list((tmp_path / "refused").glob(".*.tmp.npy"))  # the failed build left nothing behind
    skipping = OccupancyWindows(index, 11, mode="sequential", skip_bad=True)
    assert len(skipping.skipped) == 1 and str(broken) in skipping.skipped[0][0]
    assert len(skipping) == len(data) - 11  # the 11 windows that contain frame 10 of scene 1
    assert all(not (s == 1 and t <= 10 < t + 11) for s, t in skipping.windows)
    cached = OccupancyWindows(index, 11, mode="sequential", skip_bad=True, cache=tmp_path / "cache")
    assert len(cached) == len(skipping)


def test_dataloader_with_workers_and_padding(synthetic):
    data = OccupancyWindows(synthetic, 6, seed=0)
    loader = DataLoader(data, batch_size=3, num_workers=2, collate_fn=collate_windows)
    batch = next(iter(loader))
    assert batch["occ"].shape == (3, 6, 100, 100, 8)
    assert batch["rel_poses"].shape == (3, 6, 2) and batch["commands"].shape == (3, 6, 3)
    n = batch["agents"]["valid"].shape[2]
    assert batch["agents"]["boxes"].shape == (3, 6, n, 7)
    assert batch["agents"]["box_fut_trajs"].shape == (3, 6, n, 6, 2)
    assert len(batch["scene"]) == 3


def test_window_longer_than_any_scene(synthetic):
    with pytest.raises(ValueError, match="No window of 99 frames"):
        OccupancyWindows(synthetic, 99)
