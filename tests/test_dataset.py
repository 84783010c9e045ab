"""Windows of frames: random and sequential, the decoded cache, bad frames, DataLoader workers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from occworlds.data import FrameCache, OccupancyFileError, OccupancyWindows, collate_windows, read_frame


def test_sequential_windows_cover_every_start(synthetic):
    data = OccupancyWindows(synthetic, 11, mode="sequential")
    assert len(data) == sum(len(s) - 11 + 1 for s in synthetic.scenes)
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
    occworld = OccupancyWindows(synthetic, 11, mode="sequential", occworld_windows=True)
    assert len(occworld) == len(data) - len(synthetic.scenes)  # OccWorld's traverse drops one more window per scene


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


def test_bad_frames_raise_or_are_skipped(synthetic, tmp_path):
    import shutil

    from occworlds.data import SceneIndex

    root = tmp_path / "copy"
    shutil.copytree(synthetic.root, root)
    index = SceneIndex.load(root)
    broken = index.frame_path(index.scenes[1], 10)
    broken.write_bytes(broken.read_bytes()[:200])  # truncated
    data = OccupancyWindows(index, 11, mode="sequential")
    bad_item = next(i for i, (s, t) in enumerate(data.windows) if s == 1 and t <= 10 < t + 11)
    with pytest.raises(OccupancyFileError, match=f"{broken.name}: corrupt or truncated npz"):
        data[bad_item]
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
