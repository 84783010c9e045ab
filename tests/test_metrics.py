"""The evaluation protocol, checked against values worked out by hand."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from conftest import shared_path

from occworlds.data import OccupancyWindows
from occworlds.evaluation import evaluate_forecasting
from occworlds.metrics import (
    Bootstrap,
    EvaluationReport,
    OccupancyIoU,
    PlanningMetric,
    SceneStatistics,
    agent_occupancy,
    occupancy_obstacles,
    scores_from_counts,
    time_forecast,
    trajectory_collisions,
)
from occworlds.metrics.planning import ego_footprint, fill_polygon
from occworlds.models import Forecast

FIXTURES = Path(__file__).parent / "fixtures"


def grid(values, free=3):
    """A (1, 1, n, 1, 1) occupancy from a list of ids."""
    return torch.tensor(values).view(1, 1, -1, 1, 1)


# ---- occupancy -----------------------------------------------------------------------------------


def test_known_confusion_counts():
    metric = OccupancyIoU(1, num_classes=4, free_class=3)
    metric.update(grid([0, 1, 1, 3]), grid([0, 0, 1, 3]))
    scores = metric.compute()
    # class 0: TP 1, GT 2, pred 1 -> 1/2; class 1: TP 1, GT 1, pred 2 -> 1/2; class 2 absent -> 1
    assert scores.per_class[0] == pytest.approx([50.0, 50.0, 100.0])
    assert scores.miou[0] == pytest.approx(200 / 3)
    assert scores.iou[0] == pytest.approx(100.0)  # occupied 3 of 3 in both


def test_absent_classes_are_counted_and_a_present_class_mean_sits_beside_occworlds(tmp_path):
    metric = OccupancyIoU(6, num_classes=4, free_class=3)
    pred = grid([0, 1, 1, 3]).repeat(1, 6, 1, 1, 1)
    metric.update(pred, grid([0, 0, 1, 3]).repeat(1, 6, 1, 1, 1))
    scores = metric.compute()
    assert scores.absent == [1] * 6  # class 2: no voxel in the truth, scored 100 by OccWorld's rule
    assert scores.miou_present[0] == pytest.approx(50.0) and scores.miou[0] == pytest.approx(200 / 3)
    text = EvaluationReport(name="m", forecasting=scores).to_markdown()
    assert "1 / 1 / 1 of 3 classes have no voxel in the ground truth at 1 / 2 / 3 s" in text
    assert "read mIoU (present)" in text
    # OccWorld's mIoU and the present-class one side by side in the one table, never one alone
    assert "| m | 66.67 | 66.67 | 66.67 | 66.67 | 50.00 | 50.00 | 50.00 | 50.00 |" in text
    everything = OccupancyIoU(6, num_classes=4, free_class=3)
    full = grid([0, 1, 2, 3]).repeat(1, 6, 1, 1, 1)
    everything.update(full, full)
    assert "present" not in EvaluationReport(forecasting=everything.compute()).to_markdown()  # no such columns


def test_absent_class_scores_one_even_when_predicted():
    metric = OccupancyIoU(1, num_classes=4, free_class=3)
    metric.update(grid([2, 2, 3, 3]), grid([3, 3, 3, 3]))
    scores = metric.compute()
    assert scores.per_class[0] == [100.0, 100.0, 100.0]
    assert scores.iou[0] == 100.0  # OccWorld scores the binary IoU by the same rule: no occupied truth, 1


def test_all_free_prediction():
    metric = OccupancyIoU(1, num_classes=4, free_class=3)
    metric.update(grid([3, 3, 3, 3]), grid([0, 1, 3, 3]))
    scores = metric.compute()
    assert scores.per_class[0] == [0.0, 0.0, 100.0]
    assert scores.iou[0] == 0.0


def test_perfect_and_one_voxel_shift():
    target = torch.full((1, 1, 8, 4, 2), 17)
    target[0, 0, 2:5, 1, 0] = 0  # a bar of 3 voxels of class 0
    metric = OccupancyIoU(1)
    metric.update(target, target)
    assert metric.compute().miou == [100.0] and metric.compute().iou == [100.0]
    shifted = target.roll(1, dims=2)
    metric.reset()
    metric.update(shifted, target)
    scores = metric.compute()
    assert scores.per_class[0][0] == pytest.approx(50.0)  # TP 2, GT 3, pred 3: 2 / 4
    assert scores.iou[0] == pytest.approx(50.0)
    assert scores.miou[0] == pytest.approx((50.0 + 16 * 100.0) / 17)  # the 16 absent classes score 1


def test_counts_accumulate_over_the_dataset_not_per_sample():
    metric = OccupancyIoU(1, num_classes=4, free_class=3)
    metric.update(grid([0, 3, 3, 3]), grid([0, 3, 3, 3]))  # IoU 1 alone
    metric.update(grid([3, 3, 3, 3]), grid([0, 0, 0, 3]))  # IoU 0 alone
    assert metric.compute().per_class[0][0] == pytest.approx(25.0)  # 1 / (4 + 1 - 1), not (1 + 0) / 2


def test_steps_are_separate_and_masks_restrict():
    metric = OccupancyIoU(2, num_classes=4, free_class=3)
    pred = torch.tensor([[0, 0, 3, 3], [0, 0, 3, 3]]).view(1, 2, 4, 1, 1)
    target = torch.tensor([[0, 0, 3, 3], [0, 1, 3, 3]]).view(1, 2, 4, 1, 1)
    metric.update(pred, target)
    scores = metric.compute()
    assert scores.per_class[0][:2] == [100.0, 100.0] and scores.per_class[1][:2] == pytest.approx([50.0, 0.0])
    metric.reset()
    mask = torch.tensor([[1, 1, 1, 1], [1, 0, 1, 1]]).view(1, 2, 4, 1, 1).bool()
    metric.update(pred, target, mask)  # the wrong voxel is outside the mask
    assert metric.compute().per_class[1][:2] == [100.0, 100.0]


def test_bad_metric_input():
    with pytest.raises(ValueError, match=r"must both be \(B, 2, X, Y, Z\)"):
        OccupancyIoU(2).update(
            torch.zeros(1, 1, 2, 2, 2, dtype=torch.long), torch.zeros(1, 1, 2, 2, 2, dtype=torch.long)
        )


def _ddp_worker(rank, world, path, preds, targets, plans, truths, out):
    dist.init_process_group("gloo", init_method=f"file://{path}", rank=rank, world_size=world)
    occupancy, planning = OccupancyIoU(1, num_classes=4, free_class=3), PlanningMetric()
    empty = np.zeros((6, 200, 200), bool)
    for i in range(rank, len(preds), world):  # scene-0 and scene-1 are seen by both processes
        occupancy.update(preds[i], targets[i], scenes=[f"scene-{i // 2}"])
        planning.update(plans[i], truths[i], empty, scene=f"scene-{i // 2}")
    names, counts = occupancy.scene_counts()
    out[rank] = (occupancy.compute(), planning.compute().values, names, counts, planning.scene_sums()[2])
    dist.destroy_process_group()


def test_accumulation_is_distributed_safe(tmp_path):
    g = torch.Generator().manual_seed(0)
    preds = [torch.randint(0, 4, (1, 1, 6, 1, 1), generator=g) for _ in range(4)]
    targets = [torch.randint(0, 4, (1, 1, 6, 1, 1), generator=g) for _ in range(4)]
    plans = [np.cumsum(np.random.default_rng(i).normal(size=(6, 2)), 0) for i in range(4)]
    truths = [np.cumsum(np.random.default_rng(10 + i).normal(size=(6, 2)), 0) for i in range(4)]
    single, planning = OccupancyIoU(1, num_classes=4, free_class=3), PlanningMetric()
    for i, (p, t, a, b) in enumerate(zip(preds, targets, plans, truths)):
        single.update(p, t, scenes=[f"scene-{i // 2}"])
        planning.update(a, b, np.zeros((6, 200, 200), bool), scene=f"scene-{i // 2}")
    out = mp.Manager().dict()
    mp.spawn(_ddp_worker, args=(2, str(tmp_path / "rdv"), preds, targets, plans, truths, out), nprocs=2, join=True)
    assert out[0][0] == out[1][0] == single.compute()
    assert out[0][1] == pytest.approx(planning.compute().values)
    # each scene's counts whole on every process, for the intervals: a scene split between them added up
    names, counts = single.scene_counts()
    assert out[0][2] == out[1][2] == names and np.array_equal(out[0][3], counts) and np.array_equal(out[1][3], counts)
    assert np.allclose(out[1][4], planning.scene_sums()[2])


# ---- planning ------------------------------------------------------------------------------------

PLAN = np.array([[0, 1], [0, 2], [0, 3], [0, 4], [0, 5], [0, 6]], float)
TRUTH = np.array([[0, 1], [0, 2], [1, 3], [1, 4], [2, 5], [3, 6]], float)  # errors 0, 0, 1, 1, 2, 3


def test_l2_in_both_conventions():
    metric = PlanningMetric()
    sample = metric.update(PLAN, TRUTH, np.zeros((6, 200, 200), bool))
    assert sample["l2_at_1s"] == 0 and sample["l2_avg_1s"] == 0
    assert sample["l2_at_2s"] == 1 and sample["l2_avg_2s"] == 0.5
    assert sample["l2_at_3s"] == 3 and sample["l2_avg_3s"] == pytest.approx(7 / 6)
    scores = metric.compute()
    assert scores["l2_at_mean"] == pytest.approx(4 / 3)
    assert scores.samples == 1


def _car_ahead() -> np.ndarray:
    """An 8 m long car standing 10 m ahead of the ego on its lane (heading forward: yaw pi / 2)."""
    boxes = np.array([[0.0, 10.0, 0.0, 8.0, 1.9, 1.6, np.pi / 2]])
    return agent_occupancy(boxes, np.array([4]), np.zeros((1, 6, 2)), np.ones((1, 6)), np.zeros((1, 6)))


def test_collision_counted_unless_the_ground_truth_collides_too():
    occupancy = _car_ahead()
    planned = np.array([[0, 2], [0, 3], [0, 8], [0, 10], [0, 12], [0, 14]], float)  # drives into the car
    swerving = np.array([[1, 2], [2, 3], [4, 8], [5, 10], [6, 12], [7, 14]], float)  # passes it on the right
    assert trajectory_collisions(planned, occupancy).tolist() == [False, False, True, True, True, True]
    assert not trajectory_collisions(swerving, occupancy).any()
    sample = PlanningMetric().update(planned, swerving, occupancy)
    assert (sample["collision_at_1s"], sample["collision_avg_1s"]) == (0.0, 0.0)
    assert (sample["collision_at_2s"], sample["collision_avg_2s"]) == (1.0, 0.5)
    assert (sample["collision_at_3s"], sample["collision_avg_3s"]) == (1.0, pytest.approx(4 / 6))
    excluded = PlanningMetric().update(planned, planned, occupancy)  # the ground truth collides itself
    assert all(excluded[f"collision_{c}_{s}s"] == 0 for c in ("at", "avg") for s in (1, 2, 3))


def test_only_vehicles_and_pedestrians_are_obstacles():
    boxes = np.array([[0.0, 10.0, 0.0, 8.0, 1.9, 1.6, np.pi / 2]] * 3)
    occupancy = agent_occupancy(boxes, np.array([1, 8, 0]), np.zeros((3, 6, 2)), np.ones((3, 6)), np.zeros((3, 6)))
    assert not occupancy.any()  # a barrier, a cone and 'others'
    moving = agent_occupancy(
        boxes[:1], np.array([7]), np.tile([[0.0, 2.0]], (1, 6, 1)), np.ones((1, 6)), np.zeros((1, 6))
    )
    rows = [np.nonzero(moving[t].any(1))[0].mean() for t in range(6)]
    assert np.allclose(np.diff(rows), -4)  # 2 m forward per step = 4 rows up


def test_ego_box_and_polygons_are_st_p3s_pixels():
    footprint = ego_footprint()
    assert set(map(tuple, footprint.astype(int))) == {(r, c) for r in range(97, 105) for c in range(98, 102)}
    golden = np.load(FIXTURES / "opencv_fillpoly.npz")  # OpenCV fillPoly of 300 random boxes
    for corners, packed in zip(golden["corners"], golden["masks"]):
        expected = np.unpackbits(packed)[: 200 * 200].reshape(200, 200).astype(bool)
        assert np.array_equal(fill_polygon(corners), expected)


def test_occupancy_based_obstacles():
    semantics = np.full((6, 10, 10, 2), 17, np.uint8)
    semantics[:, 9, 5, 1] = 4  # a car column at x = 9.5 * 0.4 - 2 = 1.8 m ahead in the ego frame, y = 0.2
    lidar_from_ego = np.array([[0, -1, 0, 0], [1, 0, 0, -0.94], [0, 0, 1, -1.84], [0, 0, 0, 1.0]])
    obstacles = occupancy_obstacles(semantics, np.repeat(lidar_from_ego[None], 6, 0), lidar_from_ego, 0.4)
    rows, cols = np.nonzero(obstacles[0])
    # ego (1.8, 0.2) -> lidar (x right, y forward) (-0.2, 0.86) -> row (50 - 0.86) / 0.5, column (50 - 0.2) / 0.5
    assert (rows.tolist(), cols.tolist()) == ([98], [99])


# ---- intervals -----------------------------------------------------------------------------------


def scene_metric(scenes: list[torch.Tensor], truths: list[torch.Tensor]) -> OccupancyIoU:
    metric = OccupancyIoU(1, num_classes=4, free_class=3)
    for i, (pred, truth) in enumerate(zip(scenes, truths)):
        metric.update(pred, truth, scenes=[f"scene-{i}"] * pred.shape[0])
    return metric


def test_scene_counts_add_up_to_the_dataset_and_score_like_it():
    g = torch.Generator().manual_seed(0)
    preds = [torch.randint(0, 4, (2, 1, 5, 1, 1), generator=g) for _ in range(4)]
    truths = [torch.randint(0, 4, (2, 1, 5, 1, 1), generator=g) for _ in range(4)]
    metric = scene_metric(preds, truths)
    names, counts = metric.scene_counts()
    assert names == ["scene-0", "scene-1", "scene-2", "scene-3"] and counts.shape == (
        4,
        1,
        5,
        3,
    )  # 3 classes, occupied, movable
    pooled = OccupancyIoU(1, num_classes=4, free_class=3)
    pooled.update(torch.cat(preds), torch.cat(truths))
    assert metric.compute() == pooled.compute()  # per-scene bookkeeping changes no figure
    # a batch mixing scenes goes to each sample's own scene
    mixed = OccupancyIoU(1, num_classes=4, free_class=3)
    mixed.update(torch.cat(preds[:2]), torch.cat(truths[:2]), scenes=["scene-0"] * 2 + ["scene-1"] * 2)
    assert np.array_equal(mixed.scene_counts()[1], counts[:2])
    with pytest.raises(ValueError, match="names 1 scenes for a batch of 2"):
        mixed.update(preds[0], truths[0], scenes=["x"])


def test_bootstrap_intervals_cover_the_figure_and_are_repeatable():
    g = torch.Generator().manual_seed(1)
    truths = [torch.randint(0, 4, (1, 1, 40, 1, 1), generator=g) for _ in range(12)]
    noisy = [
        torch.where(torch.rand(t.shape, generator=g) < 0.3, torch.randint(0, 4, t.shape, generator=g), t)
        for t in truths
    ]
    report = EvaluationReport("noisy", reconstruction=scene_metric(noisy, truths).compute())
    names, counts = scene_metric(noisy, truths).scene_counts()
    report.statistics = SceneStatistics(names, counts)
    low, high = report.intervals()["miou"]
    assert low < report.reconstruction.miou[0] < high and high - low > 1
    assert report.intervals() == report.intervals()  # a fixed seed: the same table every time
    alike = SceneStatistics(names, np.repeat(counts[:1], 12, 0))  # twelve copies of one scene: no spread
    assert EvaluationReport(reconstruction=report.reconstruction, statistics=alike).intervals()["miou"][
        1
    ] == pytest.approx(EvaluationReport(reconstruction=report.reconstruction, statistics=alike).intervals()["miou"][0])


def test_paired_differences_separate_a_better_row_and_not_an_equal_one():
    g = torch.Generator().manual_seed(2)
    truths = [torch.randint(0, 4, (1, 6, 30, 1, 1), generator=g) for _ in range(8)]

    def corrupted(rate: float) -> list[torch.Tensor]:
        return [torch.where(torch.rand(t.shape, generator=g) < rate, (t + 1) % 4, t) for t in truths]

    def report(name: str, preds: list[torch.Tensor]) -> EvaluationReport:
        metric = OccupancyIoU(6, num_classes=4, free_class=3)
        for i, (p, t) in enumerate(zip(preds, truths)):
            metric.update(p, t, scenes=[f"scene-{i}"])
        names, counts = metric.scene_counts()
        return EvaluationReport(name, forecasting=metric.compute(), statistics=SceneStatistics(names, counts))

    good, bad, twin = report("good", corrupted(0.1)), report("bad", corrupted(0.6)), report("twin", corrupted(0.1))
    ahead = {d.figure: d for d in good.differences(bad)}
    assert ahead["miou_mean"].beyond and ahead["miou_mean"].value > 0 and ahead["iou_mean"].low > 0
    same = {d.figure: d for d in good.differences(good)}
    assert not same["miou_mean"].beyond and same["miou_mean"].value == 0
    good.references = [bad, twin]
    table = good.to_markdown()
    assert "| good minus |" in table and "| bad | **+" in table and "Only 8 scenes" in table
    saved = json.loads(json.dumps(good.to_dict()))
    assert saved["differences"]["bad"][0]["beyond"] and set(saved["intervals"]) >= {"miou_mean", "iou_1s"}
    again = EvaluationReport.from_dict(saved)  # what is measured comes back; the rest is computed again
    assert again.to_markdown() == table and again.to_dict() == saved


def test_seeds_cross_the_scenes_and_widen_the_interval():
    counts = np.random.default_rng(0).uniform(1, 1.1, (10, 3))  # ten similar scenes, one figure: the ratio of two sums

    def ratio(summed: np.ndarray) -> dict[str, np.ndarray]:
        return {"ratio": summed[:, 0] / summed[:, 1]}

    one = Bootstrap(10).interval([counts], ratio)["ratio"]
    seeds = [counts, counts * [1.5, 1, 1], counts * [0.7, 1, 1]]  # three seeds scoring far apart
    crossed = Bootstrap(10).interval(seeds, ratio)["ratio"]
    assert crossed[1] - crossed[0] > 3 * (one[1] - one[0])
    with pytest.raises(ValueError, match="Statistics of 9 scenes for a bootstrap over 10"):
        Bootstrap(10).draws([counts[:9]], ratio)


# ---- reports, timing, the whole protocol -------------------------------------------------------------


def test_report_tables_and_json(tmp_path):
    occupancy = OccupancyIoU(6)
    g = torch.Generator().manual_seed(0)
    occupancy.update(
        torch.randint(0, 18, (1, 6, 4, 4, 2), generator=g), torch.randint(0, 18, (1, 6, 4, 4, 2), generator=g)
    )
    planning = PlanningMetric()
    planning.update(PLAN, TRUTH, np.zeros((6, 200, 200), bool))
    report = EvaluationReport("toy", forecasting=occupancy.compute(), planning=planning.compute(), fps=2.5)
    table = report.to_markdown()
    row = next(line for line in table.splitlines() if line.startswith("| toy"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    miou = occupancy.compute().miou
    assert cells[1:5] == [
        f"{miou[1]:.2f}",
        f"{miou[3]:.2f}",
        f"{miou[5]:.2f}",
        f"{(miou[1] + miou[3] + miou[5]) / 3:.2f}",
    ]
    header = [c.strip() for c in table.splitlines()[0].strip("|").split("|")]
    l2 = header.index("L2 1s")
    assert cells[l2 : l2 + 4] == ["0.00", "1.00", "3.00", "1.33"] and cells[-2:] == ["2.50", "-"]
    assert "| L2 averaged to t (m), ST-P3 | 0.00 | 0.50 | 1.17 | 0.56 |" in table
    path = report.save(tmp_path / "report.json")
    assert path.with_suffix(".md").read_text().startswith("| Method")
    assert '"l2_avg_3s"' in path.read_text()


def test_forecast_timing_states_what_it_timed():
    from occworlds import build_model

    model = build_model("occworld-tiny", tokenizer={"grid_size": [32, 32, 4]}).eval()
    commands = torch.eye(3)[[2] * 5][None]
    timing = time_forecast(
        model, torch.zeros(1, 3, 32, 32, 4, dtype=torch.long), torch.zeros(1, 3, 2), commands, 2, repeats=1
    )
    assert timing.batch == 1 and timing.steps == 2 and timing.fps > 0 and "threads" in timing.device
    assert timing.fps == pytest.approx(2 / timing.seconds_per_forecast)


class Oracle(torch.nn.Module):
    """Forecasts the truth of the windows it is shown, in order: the protocol must then score perfectly."""

    def __init__(self, windows: OccupancyWindows, history: int, target: str = "occworld") -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))
        self.windows, self.history, self.calls, self.name = windows, history, 0, "oracle"
        self.target = target
        self.tokenizer = type("T", (), {"num_classes": 18, "cfg": type("C", (), {"free_class": 17})})()

    def forecast(self, occ, rel_poses, commands, steps, future_commands="ground_truth"):
        item = self.windows[self.calls]
        self.calls += 1
        future = slice(self.history, self.history + steps)
        if self.target == "exact":
            trajectory = item["ego_future"][self.history, :steps][None]
        else:
            trajectory = item["rel_poses"][future].cumsum(0)[None]
        return Forecast(
            item["occ"][future][None].long(), trajectory, torch.zeros(1, steps, 3, 2), commands[:, future], []
        )


@pytest.mark.parametrize("target", ["occworld", "exact"])
def test_the_protocol_scores_a_perfect_forecast_perfectly(synthetic, target):
    windows = OccupancyWindows(synthetic, 11, mode="sequential")
    limit = 36  # scene 1's windows from 29 on turn, where the two targets part
    protocol = dict(limit=limit, planning_target=target, progress=False)
    report = evaluate_forecasting(Oracle(windows, 5, target), windows, **protocol)
    assert report.forecasting.miou == [100.0] * 6 and report.forecasting.iou == [100.0] * 6
    assert report.planning["l2_at_3s"] == 0 and report.planning["collision_avg_3s"] == 0
    assert report.planning.samples == limit and report.fps > 0
    assert report.notes["planning_target"] == target
    other = "exact" if target == "occworld" else "occworld"
    crossed = evaluate_forecasting(Oracle(windows, 5, other), windows, **protocol)
    assert crossed.planning["l2_at_3s"] > 0.01  # the target really is the one asked for
    table = report.to_markdown()
    assert f"planning target: {target}" in table and f"Planning (target: {target})" in table


def test_planning_targets_on_real_mini_val_poses(tmp_path):
    from occworlds.data.geometry import future_positions
    from occworlds.data.infos import index_from_infos, load_infos, scenes_of
    from occworlds.metrics import ground_truth_trajectory

    infos = load_infos(shared_path("data", "nuscenes_mini_infos", "nuscenes_mini_infos_val.pkl"))
    index = index_from_infos(infos, tmp_path)
    checked = 0
    for scene, (_, _, frames) in zip(index.scenes, scenes_of(infos)):
        positions, valid = future_positions(scene.arrays["ego2global"] @ scene.arrays["lidar2ego"])
        window = [torch.from_numpy(a)[None] for a in (scene.arrays["rel_poses"], positions, valid)]
        for t in range(len(scene) - 6):
            exact = ground_truth_trajectory(*window, t, 6, "exact")[0].numpy()
            summed = np.cumsum(np.asarray(frames[t]["gt_ego_fut_trajs"], np.float64), 0)  # float32 steps
            np.testing.assert_allclose(exact, summed, rtol=0, atol=1e-6)
            # OccWorld: GT = cumsum(rel_poses[5:11]) of the window, rel_poses[i] = info[idx + i]["gt_ego_fut_trajs"][0]
            official = torch.tensor(np.stack([frames[t + i]["gt_ego_fut_trajs"][0] for i in range(6)])).cumsum(0)
            assert torch.equal(ground_truth_trajectory(*window, t, 6, "occworld")[0], official)
            checked += 1
        with pytest.raises(ValueError, match="past its scene's end"):
            ground_truth_trajectory(*window, len(scene) - 6, 6, "exact")
    assert checked == 69


def test_the_movable_classes_are_scored_apart_as_cam4doccs_general_movable_objects():
    """A car forecast as a truck: wrong for the per-class mIoU of the movable classes, right for the
    merged movable IoU (Cam4DOcc's GMO); a road-only ground truth has no movable figure (NaN)."""
    truth = torch.full((1, 2, 4, 4, 1), 17)
    truth[:, :, :2] = 11  # road
    truth[:, 0, 2, :2] = 4  # step 0: a car
    pred = truth.clone()
    pred[:, 0, 2, :2] = 10  # ... forecast as a truck
    metric = OccupancyIoU(2)
    metric.update(pred, truth)
    scores = metric.compute()
    assert scores.movable_iou[0] == 100.0 and scores.movable_miou[0] == 0.0  # car's IoU 0; truck absent
    assert np.isnan(scores.movable_iou[1]) and np.isnan(scores.movable_miou[1])
    assert scores.per_class[0][4] == 0.0 and scores.miou_present[0] == pytest.approx(50.0)  # road 100, car 0
    _, counts = metric.scene_counts()
    old = scores_from_counts(counts.sum(0)[:, :-1], classes=17)  # counts saved before the movable row
    assert "movable_iou" not in old and old["movable_miou"][0] == 0.0
    np.testing.assert_allclose(old["miou"], scores.miou)
