"""The synthetic world: determinism, the classes and commands it produces, and consistent ego motion."""

from __future__ import annotations

import numpy as np
import pytest

from occworlds.data import OccupancyWindows, SceneIndex, SynthConfig, read_frame, synthesize
from occworlds.data.synthetic.render import visibility
from occworlds.errors import InputError

STATIC = [0, 1, 8, 11, 12, 13, 14, 15, 16]  # classes that never move (parked vehicles are left out)


def test_same_seed_same_bytes_other_seed_other_scene(tmp_path):
    config = SynthConfig(grid_size=(48, 48, 8), frames=3)
    a = synthesize(tmp_path / "a", 1, seed=3, config=config, progress=False)
    b = synthesize(tmp_path / "b", 1, seed=3, config=config, progress=False)
    c = synthesize(tmp_path / "c", 1, seed=4, config=config, progress=False)
    fa, fb, fc = (read_frame(i.frame_path(i.scenes[0], 2), grid_size=(48, 48, 8)) for i in (a, b, c))
    assert all(np.array_equal(fa[k], fb[k]) for k in fa)
    assert not np.array_equal(fa["semantics"], fc["semantics"])
    np.testing.assert_array_equal(a.scenes[0].arrays["rel_poses"], b.scenes[0].arrays["rel_poses"])


def test_every_class_and_every_command_occurs(synthetic):
    counts = np.zeros(18, np.int64)
    for scene in synthetic.scenes:
        for t in range(len(scene)):
            counts += np.bincount(
                read_frame(synthetic.frame_path(scene, t), grid_size=(100, 100, 8))["semantics"].ravel(), minlength=18
            )
    assert (counts > 0).all(), f"classes never generated: {np.nonzero(counts == 0)[0].tolist()}"
    commands = sum(scene.arrays["commands"].sum(0) for scene in synthetic.scenes)
    assert (commands > 0).all(), commands  # turn right, turn left, go straight
    for scene in synthetic.scenes:
        assert set(scene.arrays["box_classes"].tolist()) <= set(range(11))
        assert len(scene.arrays["boxes"]) > 0


def _warp_agreement(synthetic: SceneIndex, scene, t: int, motion: np.ndarray) -> float:
    """Share of static voxels of frame t+1 that carry the same class in frame t after warping by `motion`
    (frame t's ego frame from frame t+1's)."""
    X, Y, Z = synthetic.grid_size
    v = synthetic.grid["voxel_size"]
    a = read_frame(synthetic.frame_path(scene, t), grid_size=(X, Y, Z))["semantics"]
    b = read_frame(synthetic.frame_path(scene, t + 1), grid_size=(X, Y, Z))["semantics"]
    i, j = np.meshgrid(np.arange(X), np.arange(Y), indexing="ij")
    pts = np.stack(
        [(i + 0.5) * v - X * v / 2, (j + 0.5) * v - Y * v / 2, np.zeros_like(i, float), np.ones_like(i, float)], -1
    )
    warped = pts.reshape(-1, 4) @ motion.T
    wi = np.floor((warped[:, 0] + X * v / 2) / v).astype(int)
    wj = np.floor((warped[:, 1] + Y * v / 2) / v).astype(int)
    inside = (wi >= 0) & (wi < X) & (wj >= 0) & (wj < Y)
    la, lb = a[wi[inside], wj[inside]], b.reshape(X * Y, Z)[inside]  # (n, Z) each
    static = np.isin(la, [*STATIC, 17]) & np.isin(lb, [*STATIC, 17]) & ((la != 17) | (lb != 17))
    return float((la == lb)[static].mean())


def test_static_world_agrees_between_frames_after_the_ego_motion(synthetic):
    window = OccupancyWindows(synthetic, 11, mode="sequential")
    scene = synthetic.scenes[0]
    assert [start for s, start in window.windows if s == 0] == list(range(len(scene) - 11))  # in time order
    ego = scene.arrays["ego2global"]
    moving = [t for t in range(len(scene) - 1) if np.linalg.norm(ego[t + 1, :3, 3] - ego[t, :3, 3]) > 1.5]
    assert len(moving) > 10
    right = [_warp_agreement(synthetic, scene, t, np.linalg.inv(ego[t]) @ ego[t + 1]) for t in moving[:5]]
    wrong = [_warp_agreement(synthetic, scene, t, np.eye(4)) for t in moving[:5]]  # as if the ego stood still
    assert min(right) > 0.9, right
    assert max(wrong) < min(right) - 0.1, (right, wrong)


def test_visibility_hides_what_is_behind_a_wall():
    occupied = np.zeros((60, 60, 8), bool)
    occupied[:, :, 0] = True  # ground
    occupied[40:42, 20:40, :6] = True  # a wall 10 m ahead
    seen = visibility(occupied, 0.4, (0.0, 0.0, 1.8))
    assert seen[:, :, 0].sum() > 0.9 * 60 * 60 - 40 * 20  # the ground, but what the wall hides
    assert seen[40, 25:35, 1:6].all()  # its face
    assert not seen[45:55, 25:35, 0].any()  # the ground behind it
    assert seen[45:55, 25:35, 7].any()  # above its top


def test_class_frequencies_and_balanced_weights(synthetic, capsys):
    from occworlds.cli import main
    from occworlds.data import balanced_class_weights, class_frequencies

    frequencies = class_frequencies(synthetic)
    assert frequencies.shape == (18,) and abs(frequencies.sum() - 1) < 1e-9
    assert frequencies.argmax() == 17  # most of a driving scene is free space
    weights = balanced_class_weights(frequencies)
    assert weights[17] == 1.0 and all(w >= 1.0 for w in weights)
    rare, common = frequencies[frequencies > 0].argmin(), 11  # the rarest class weighs most
    assert weights[rare] == max(weights) > weights[common]
    assert balanced_class_weights(np.array([0.5, 0.0, 0.5]), power=1.0) == (1.0, 1.0, 1.0)  # absent: the max
    assert main(["data", "stats", str(synthetic.root)]) == 0
    assert "class_weights: [" in capsys.readouterr().out


def test_flow_carries_each_agent_voxel_onto_the_same_agent_in_the_next_frame(synthetic):
    """A moving voxel's centre plus 0.5 s of its flow, taken through both frames' ego poses, lands in a
    voxel of the same instance at the next frame; without the flow most would not."""
    assert synthetic.fields == ("flow", "instance")
    windows = OccupancyWindows(synthetic, 2, mode="sequential", fields=("flow", "instance"))
    X, Y, Z = synthetic.grid_size
    v = synthetic.grid["voxel_size"]
    landed, stayed, total = 0, 0, 0
    for item in range(0, len(windows), 7):
        sample = windows[item]
        flow, instance, ego = sample["flow"][0].numpy(), sample["instance"].numpy(), sample["ego2global"].numpy()
        assert flow.shape == (X, Y, Z, 2) and (sample["occ"][0].numpy()[instance[0] > 0] != 17).all()  # agents occupy
        i, j, k = np.nonzero(np.linalg.norm(flow, axis=-1) > 1.0)
        if not len(i):
            continue
        here = np.stack([(i + 0.5) * v - X * v / 2, (j + 0.5) * v - Y * v / 2, np.zeros(len(i)), np.ones(len(i))], -1)
        moved = here.copy()
        moved[:, :2] += flow[i, j, k] * 0.5
        for points, counter in ((moved, "landed"), (here, "stayed")):
            there = points @ (np.linalg.inv(ego[1]) @ ego[0]).T  # frame 0's ego frame -> frame 1's
            ti = np.floor((there[:, 0] + X * v / 2) / v).astype(int)
            tj = np.floor((there[:, 1] + Y * v / 2) / v).astype(int)
            inside = (ti >= 0) & (ti < X) & (tj >= 0) & (tj < Y)
            same = instance[1][ti[inside], tj[inside], k[inside]] == instance[0][i[inside], j[inside], k[inside]]
            if counter == "landed":
                landed, total = landed + same.sum(), total + inside.sum()
            else:
                stayed += same.sum()
    assert total > 500, total
    assert landed / total > 0.9 and stayed / total < landed / total - 0.2, (landed / total, stayed / total)


def test_windows_load_the_fields_asked_for_and_say_which_exist(tmp_path, synthetic):
    sample = OccupancyWindows(synthetic, 3, fields=("instance",))[0]
    assert sample["instance"].shape == (3, *synthetic.grid_size) and "flow" not in sample
    index = synthesize(tmp_path / "plain", 1, config=SynthConfig(grid_size=(16, 16, 4), frames=4), progress=False)
    index.grid.pop("fields")  # as an index of Occ3D frames, which carry none
    with pytest.raises(InputError, match=r"carry no \['flow'\]"):
        OccupancyWindows(index, 2, fields=("flow",))


def test_windows_from_the_frame_cache_read_their_fields_from_the_frame_files(tmp_path, synthetic):
    keys = ("occ", "mask_lidar", "mask_camera", "flow", "instance")
    read, cached = (
        OccupancyWindows(synthetic, 3, mode="sequential", fields=("flow", "instance"), cache=cache)
        for cache in (None, tmp_path / "cache")
    )
    for item in (0, len(read) - 1):
        assert all(np.array_equal(read[item][k].numpy(), cached[item][k].numpy()) for k in keys)
