"""The reference rows: copy-last, copy-warped and the two that move the agents, their warp, and their
place in every forecasting table."""

import math

import numpy as np
import pytest
import torch

import occworlds
from occworlds.cli import main
from occworlds.config import ConfigError
from occworlds.contract import OccupancySpec
from occworlds.data import OccupancyWindows, SynthConfig, collate_windows, synthesize
from occworlds.data.geometry import pose_matrix, yaw_matrix
from occworlds.ego import ego_steps, to_next_frame
from occworlds.errors import InputError
from occworlds.evaluation import _observed_part, evaluate_forecast_copies, evaluate_forecasting, evaluate_references
from occworlds.models.agent_motion import move_agents, move_by_flow, observed_steps
from occworlds.models.baselines import BASELINES, CopyLast, CopyWarped, Extrapolated, warp_occupancy
from occworlds.models.flow_head import token_flow

SPEC = OccupancySpec(grid_size=(8, 8, 2), voxel_size=1.0, point_cloud_range=(-4.0, -4.0, -1.0, 4.0, 4.0, 1.0))


def _poses(*matrices: np.ndarray) -> torch.Tensor:
    return torch.tensor(np.stack(matrices))[None]  # (1, S, 4, 4)


def test_warp_by_the_identity_is_a_copy():
    occ = torch.randint(0, 18, (2, 8, 8, 2))
    same = warp_occupancy(occ, torch.eye(4, dtype=torch.float64).expand(2, 3, 4, 4), SPEC)
    assert same.shape == (2, 3, 8, 8, 2) and torch.equal(same, occ[:, None].expand(-1, 3, -1, -1, -1))


def test_warp_moves_the_world_against_the_ego_and_frees_what_comes_into_view():
    occ = torch.randint(0, 17, (1, 8, 8, 2))  # no free voxel, so every free output came into view
    ahead = pose_matrix([1.0, 0.0, 0.0], np.eye(3))  # the future ego 1 m ahead: target point p is p + 1 m here
    (moved,) = warp_occupancy(occ, _poses(ahead), SPEC)[0]
    assert torch.equal(moved[:-1], occ[0, 1:])  # what was 1 m ahead is now at the ego's row
    assert (moved[-1] == SPEC.free_class).all()  # the new last row came into view
    (edged,) = warp_occupancy(occ, _poses(ahead), SPEC, outside="edge")[0]
    assert torch.equal(edged[:-1], moved[:-1]) and torch.equal(edged[-1], occ[0, -1])  # or repeats the edge
    with pytest.raises(ValueError, match="'free' or 'edge'"):
        warp_occupancy(occ, _poses(ahead), SPEC, outside="unknown")


def test_warp_rotates_with_the_ego():
    occ = torch.randint(0, 17, (1, 8, 8, 2))
    left = pose_matrix([0.0, 0.0, 0.0], yaw_matrix(math.pi / 2))  # the future ego turned 90 degrees left
    (turned,) = warp_occupancy(occ, _poses(left), SPEC)[0]
    # Target x (forward) is the source's y: the target's voxel (i, j) holds the source's (7 - j, i).
    assert torch.equal(turned, occ[0].flip(0).transpose(0, 1))


def test_copy_warped_needs_the_true_poses_and_plans_like_copy_last():
    occ = torch.randint(0, 18, (1, 5, 8, 8, 2))
    rel_poses, commands = torch.rand(1, 5, 2), torch.eye(3)[[2] * 11][None]
    with pytest.raises(ValueError, match=r"ego2global \(B, 11, 4, 4\)"):
        CopyWarped(SPEC).forecast(occ, rel_poses, commands, 6)
    poses = torch.eye(4, dtype=torch.float64).expand(1, 11, 4, 4)
    warped = CopyWarped(SPEC).forecast(occ, rel_poses, commands, 6, ego2global=poses)
    copied = CopyLast(SPEC).forecast(occ, rel_poses, commands, 6)
    assert torch.equal(warped.occupancy, copied.occupancy)  # standing still, the warp is the copy
    assert torch.equal(warped.trajectory, copied.trajectory)
    assert torch.allclose(copied.trajectory[0, -1], 6 * rel_poses[0, -1])  # constant velocity


@pytest.fixture(scope="module")
def driving(tmp_path_factory):
    root = tmp_path_factory.mktemp("driving")
    synthesize(root, 1, config=SynthConfig(grid_size=(32, 32, 4), frames=13), first_scene=3, progress=False)
    return root


def test_warping_beats_copying_on_a_driving_scene(driving):
    """The ego drives: the warp keeps the static world in place, so its semantics score higher."""
    windows = OccupancyWindows(driving, 11, mode="sequential")
    last, warped = evaluate_references(windows, progress=False)
    assert (last.name, warped.name) == ("copy-last", "copy-warped")
    assert warped.forecasting.miou[0] > last.forecasting.miou[0]
    assert last.fps is None and warped.fps is None  # they compute nothing
    assert warped.planning.values == last.planning.values  # one constant-velocity plan for both


def test_eval_cli_runs_a_baseline_and_puts_the_references_under_a_model(driving, tmp_path, capsys):
    assert main(["eval", "--baseline", "copy-warped", "--data", str(driving), "--json", str(tmp_path / "w.json")]) == 0
    printed = capsys.readouterr().out
    assert "| copy-warped |" in printed and "| copy-last |" not in printed
    with pytest.raises(SystemExit):  # a model or a baseline, not both
        main(["eval", "--baseline", "copy-last", "--checkpoint", "x", "--data", str(driving)])


def test_a_report_shows_its_references_under_its_row(driving):
    windows = OccupancyWindows(driving, 11, mode="sequential")
    spec = OccupancySpec.from_grid(windows.index.grid)
    report = evaluate_forecasting(CopyLast(spec), windows, progress=False, name="model")
    report.references = evaluate_references(windows, progress=False)
    table = report.to_markdown().split("\n\n")[0].splitlines()  # the forecasting table
    rows = [line.split(" |")[0] for line in table[2:] if not line.startswith("| (95 % interval)")]
    assert rows == ["| model", "| copy-last", "| copy-warped"]
    assert [r["name"] for r in report.to_dict()["references"]] == ["copy-last", "copy-warped"]


def test_motion_compensation_moves_codes_as_the_ego_warp_moves_voxels():
    # A one-hot grid moved by whole voxels with to_next_frame is the nearest-voxel warp of the same step,
    # wherever the warp sees the old grid (cells coming into view differ: free there, the edge here).
    spec = OccupancySpec(grid_size=(16, 12, 1), voxel_size=0.4, point_cloud_range=(-3.2, -2.4, -1.0, 3.2, 2.4, -0.6))
    occ = torch.randint(0, 17, (1, 16, 12, 1), generator=torch.Generator().manual_seed(0))
    forward, left = 0.8, -0.4  # metres, ego axes: 2 voxels ahead, 1 to the right
    step = torch.eye(4, dtype=torch.float64)
    step[0, 3], step[1, 3] = forward, left  # frame t+1 in frame t
    warped = warp_occupancy(occ, step[None, None], spec)[0, 0, :, :, 0]  # (X, Y)
    one_hot = torch.nn.functional.one_hot(occ[..., 0], 18).permute(0, 3, 1, 2)[:, None].float()  # (1, 1, K, X, Y)
    rel_pose = torch.tensor([[[-left, forward]]])  # lidar axes: x right, y forward
    moved = to_next_frame(one_hot, rel_pose, (6.4, 4.8))[0, 0].argmax(0)  # (X, Y)
    seen = warped != spec.free_class
    assert seen.sum() > 100
    torch.testing.assert_close(moved[seen], warped[seen])
    assert torch.equal(moved[:-2, 1:], occ[0, 2:, :-1, 0])  # p in frame t+1 is p + (2, -1) voxels in frame t


def test_past_motion_reads_only_the_past_and_the_warp_with_agents_reads_the_ego_future(driving):
    windows = OccupancyWindows(driving, 11, mode="sequential")
    batch = collate_windows([windows[0], windows[1]])
    spec, H = OccupancySpec.from_grid(windows.index.grid), 5
    observed = (batch["occ"][:, :H].long(), ego_steps(batch, 2)[:, :H], batch["commands"])
    future = {  # another future: other poses and other boxes after the present
        "ego2global": batch["ego2global"].clone(),
        "agents": {k: v.clone() for k, v in batch["agents"].items()},
        "lidar2ego": batch["lidar2ego"],
    }
    future["ego2global"][:, H:, :2, 3] += 3.0
    future["agents"]["boxes"][:, H:, :, :2] += 2.0
    for name, reads_the_future in (("past-motion", False), ("warp+agents-cv", True)):
        row = BASELINES[name](spec)
        given = {k: batch[k] for k in row.oracle_inputs}
        same = torch.equal(
            row.forecast(*observed, 6, **given).occupancy, row.forecast(*observed, 6, **future).occupancy
        )
        assert same is not reads_the_future, name
        assert row.name == name


def copying_model(spec: OccupancySpec, **options: str) -> occworlds.models.WorldModel:
    """A world model of `spec`'s occupancy whose every token is the copy (a dominant copy prior, motion
    compensated, turns included) and which copies their voxels, with the voxel-copy `options`."""
    torch.manual_seed(0)  # the same weights for each option: they have none
    options = {"copy_prior": True, "copy_prior_gain": 1e4, "voxel_copy": True, **options}
    extent = [n * spec.voxel_size for n in spec.grid_size[:2]]  # metres: the ego steps move the grid by them
    parts = {
        "tokenizer": {"grid_size": list(spec.grid_size)},
        "forecaster": {"grid_extent": extent, "motion_compensation": True, "ego_yaw": True},
    }
    model = occworlds.build_model("occworld-tiny", **parts, **options)
    model.occupancy = spec
    return model.eval()


def copied(model: occworlds.models.WorldModel, batch: dict, H: int = 5) -> torch.Tensor:
    """The model's forecast of a batch of windows, fed the true ego steps and the fields it reads of the
    observed frames."""
    history = {key: _observed_part(batch[key], H) for key in model.observed_inputs}
    poses = ego_steps(batch, 3)
    return model.forecast(
        batch["occ"][:, :H].long(), poses[:, :H], batch["commands"], 6, future_poses=poses[:, H:], **history
    )


def inside_the_border(occ: torch.Tensor) -> torch.Tensor:
    """(B, S, X, Y, Z) -> where the grid's edge rules (the warp's and the models') cannot differ."""
    inside = torch.zeros_like(occ, dtype=torch.bool)
    inside[:, :, 1:-1, 1:-1] = True
    return inside


def test_the_voxel_copy_moves_the_grid_by_the_ego_origin_on_a_turn(synthetic):
    """rel_poses are the lidar's steps; the grid is centred on the ego origin, 0.94 m behind it. On
    windows where the ego turns, a copying model's voxels land where the true-pose warp puts them with
    voxel_copy_origin='ego', and off them with the lidar's steps taken as the grid's."""
    windows = OccupancyWindows(synthetic, 11, mode="sequential")
    batch = collate_windows([windows[40], windows[41]])
    assert ego_steps(batch, 3)[:, 5:, 2].abs().sum(1).min() > 1.0  # radians: both turn
    spec = OccupancySpec.from_grid(windows.index.grid)
    observed = (batch["occ"][:, :5].long(), batch["rel_poses"][:, :5], batch["commands"])
    warped = CopyWarped(spec, outside="edge").forecast(*observed, 6, ego2global=batch["ego2global"]).occupancy
    inside = inside_the_border(warped)
    ego = copied(copying_model(spec, voxel_copy_origin="ego"), batch).occupancy
    lidar = copied(copying_model(spec), batch).occupancy
    assert torch.equal(ego[inside], warped[inside])
    assert (lidar != warped)[inside].float().mean() > 0.01


def test_a_copying_model_with_copy_agents_moves_them_as_the_reference_does(synthetic):
    """copy_agents='last_step' moves the copied agents as warp+agents-cv does: a copying model's forecast
    is the reference's away from the border (whose edge rules differ), turns included, and the agents
    did move."""
    windows = OccupancyWindows(synthetic, 11, mode="sequential")
    batch = collate_windows([windows[0], windows[40]])
    spec = OccupancySpec.from_grid(windows.index.grid)
    still = copied(copying_model(spec, voxel_copy_origin="ego"), batch).occupancy
    moving = copied(copying_model(spec, voxel_copy_origin="ego", copy_agents="last_step"), batch).occupancy
    reference = BASELINES["warp+agents-cv"](spec)
    observed = (batch["occ"][:, :5].long(), batch["rel_poses"][:, :5], batch["commands"])
    moved = reference.forecast(*observed, 6, **{k: batch[k] for k in reference.oracle_inputs}).occupancy
    inside = inside_the_border(moved)
    assert torch.equal(moving[inside], moved[inside])
    assert (moving != still)[inside].sum() > 100  # the agents moved
    # every token kept: keeping the static world of the changed ones changes nothing
    static = copying_model(spec, voxel_copy_origin="ego", copy_agents="last_step", voxel_copy_static=True)
    assert torch.equal(copied(static, batch).occupancy, moving)


def test_one_rollout_gives_each_copy_setting_the_forecast_of_a_model_built_with_it(synthetic):
    """The copy options change only the copy after the rollout: forecast_copies and
    evaluate_forecast_copies give, from one rollout, what a model built with each setting gives."""
    windows = OccupancyWindows(synthetic, 11, mode="sequential")
    spec = OccupancySpec.from_grid(windows.index.grid)
    copies = {
        "as built": {},
        "ego-origin": {"voxel_copy_origin": "ego"},
        "copy-agents": {"voxel_copy_origin": "ego", "copy_agents": "last_step"},
        "decoded": {"voxel_copy": False},
    }
    model, batch = copying_model(spec), collate_windows([windows[0], windows[40]])
    H, poses = 5, ego_steps(batch, 3)
    observed = {key: _observed_part(batch[key], H) for key in ("agents", "ego2global", "lidar2ego")}
    shared = model.forecast_copies(
        batch["occ"][:, :H].long(), poses[:, :H], batch["commands"], 6, copies=list(copies.values()),
        future_poses=poses[:, H:], **observed,
    )  # fmt: skip
    for (name, copy), forecast in zip(copies.items(), shared, strict=True):
        alone = copied(copying_model(spec, **copy), batch)
        assert torch.equal(forecast.occupancy, alone.occupancy), name
        assert torch.equal(forecast.trajectory, alone.trajectory), name
    assert len({forecast.occupancy.sum().item() for forecast in shared}) == 4  # four different forecasts
    options = dict(limit=3, progress=False, trajectory="ground_truth")
    reports = evaluate_forecast_copies(model, windows, copies, **options)
    for (name, copy), report in zip(copies.items(), reports, strict=True):
        alone = evaluate_forecasting(copying_model(spec, **copy), windows, **options)
        assert report.name == name and report.notes["copy"] == copy
        np.testing.assert_array_equal(report.forecasting.miou, alone.forecasting.miou)
        np.testing.assert_array_equal(report.forecasting.iou, alone.forecasting.iou)
    with pytest.raises(InputError, match=r"copies may set voxel_copy, .*, copy_agents.*\['copy_prior'\]"):
        model.forecast_copies(
            batch["occ"][:, :H].long(), poses[:, :H], batch["commands"], 6, copies=[{"copy_prior": False}]
        )


def test_voxels_carried_by_flow_move_with_it_and_only_the_movable_ones():
    spec = OccupancySpec(grid_size=(8, 8, 2), voxel_size=0.4, point_cloud_range=(-1.6, -1.6, -1.0, 1.6, 1.6, 1.0))
    last = torch.full((1, 8, 8, 2), spec.free_class)
    last[0, 1, 1, 0] = 4  # a car voxel...
    last[0, 1, 2, 0] = 15  # ...beside a building
    flow = torch.zeros(1, 2, 4, 4)
    flow[0, :, 0, 0] = torch.tensor([1.6, 0.0])  # 0.8 m a frame forward: two voxels, in both of the column's
    flow[0, :, 0, 1] = torch.tensor([0.0, 50.0])  # the building's column: not movable, not carried
    moved = move_by_flow(last, flow, 4, spec)  # (1, 4, 8, 8, 2)
    for s, x in enumerate((3, 5, 7)):
        assert moved[0, s, x, 1, 0] == 4 and (moved[0, s] == 4).sum() == 1
        assert moved[0, s, 1, 1, 0] == spec.free_class and moved[0, s, 1, 2, 0] == 15
    assert (moved[0, 3] == 4).sum() == 0  # carried out of the grid at the fourth step


def test_copy_agents_flow_carries_the_agents_at_the_flow_heads_flow(synthetic, monkeypatch):
    """With the flow head giving the last frame's true flow (an oracle), copy_agents='flow' puts more of
    the movable voxels where they will be than copying them where they were."""
    windows = OccupancyWindows(synthetic, 11, mode="sequential", fields=("flow",))
    batch = collate_windows([windows[0], windows[40]])
    spec = OccupancySpec.from_grid(windows.index.grid)
    model = copying_model(spec, voxel_copy_origin="ego", flow_head=True)
    true = token_flow(batch["flow"][:, 4:5], model.tokenizer.scales[-1].grid)[0]  # (B, 1, 2, h, w): frame H-1
    monkeypatch.setattr(model.flow_head, "forward", lambda previous, codes, logits, book: true)
    H, poses = 5, ego_steps(batch, 3)
    observed = {key: _observed_part(batch[key], H) for key in model.observed_inputs}
    still, carried = (f.occupancy for f in model.forecast_copies(
        batch["occ"][:, :H].long(), poses[:, :H], batch["commands"], 6, copies=[{}, {"copy_agents": "flow"}],
        future_poses=poses[:, H:], **observed,
    ))  # fmt: skip
    truth = batch["occ"][:, H:].long()
    movable = torch.isin(truth, torch.tensor([4, 7, 10]))  # cars, pedestrians, trucks
    hits = {name: (occ == truth)[movable].sum().item() for name, occ in (("still", still), ("flow", carried))}
    assert hits["flow"] > 1.2 * hits["still"], hits
    with pytest.raises(ConfigError, match="copy_agents='flow' carries the agents at the flow head's flow"):
        copying_model(spec, copy_agents="flow")


def test_copy_agents_asks_for_the_boxes_and_for_voxel_copy(driving):
    for option in ({"copy_agents": "last_step"}, {"voxel_copy_origin": "ego"}, {"voxel_copy_static": True}):
        with pytest.raises(ConfigError, match="set voxel_copy=true too"):
            occworlds.build_model("occworld-tiny", voxel_copy=False, **option)
    windows = OccupancyWindows(driving, 11, mode="sequential")
    spec = OccupancySpec.from_grid(windows.index.grid)
    model = copying_model(spec, copy_agents="last_step")
    assert model.observed_inputs == ("agents", "ego2global", "lidar2ego")
    assert copying_model(spec, voxel_copy_origin="ego").observed_inputs == ("lidar2ego",)
    assert copying_model(spec).observed_inputs == ()
    batch = collate_windows([windows[0]])
    observed = (batch["occ"][:, :5].long(), ego_steps(batch, 3)[:, :5], batch["commands"])
    with pytest.raises(InputError, match="agents, ego2global, lidar2ego not given"):
        model.forecast(*observed, 2)
    with pytest.raises(InputError, match="ego2global must be finite"):
        poses = batch["ego2global"][:, :5].clone()
        poses[0, 4, 0, 3] = float("nan")
        agents = {k: v[:, :5] for k, v in batch["agents"].items()}
        model.forecast(*observed, 2, agents=agents, ego2global=poses, lidar2ego=batch["lidar2ego"][:, :5])


def test_a_scene_forecast_gives_a_copy_agents_model_its_observed_boxes(synthetic, tmp_path):
    from occworlds.forecast import forecast_scene

    spec = OccupancySpec.from_grid(OccupancyWindows(synthetic, 11, mode="sequential").index.grid)
    frames = {}
    for option in ("still", "last_step"):
        model = copying_model(spec, copy_agents=option)
        frames[option] = forecast_scene(model, synthetic.root, tmp_path / option, pictures=False)["result"]
    assert torch.equal(frames["still"].tokens[-1], frames["last_step"].tokens[-1])
    assert (frames["still"].occupancy != frames["last_step"].occupancy).sum() > 100  # the agents moved


def test_moving_the_agents_at_their_last_motion_pays_on_the_movable_classes(synthetic):
    """On scenes with traffic, the agents moved at their last observed step score the movable classes
    higher than the same ego extrapolation with the agents left where they were."""
    windows = OccupancyWindows(synthetic, 11, mode="sequential")
    spec = OccupancySpec.from_grid(windows.index.grid)
    options = dict(limit=24, progress=False)
    still = evaluate_forecasting(Extrapolated(spec), windows, **options).forecasting
    moved = evaluate_forecasting(BASELINES["past-motion"](spec), windows, **options).forecasting
    assert np.nanmean(moved.movable_iou[:2]) > np.nanmean(still.movable_iou[:2]) + 5, (
        moved.movable_iou,
        still.movable_iou,
    )
    assert np.mean(moved.iou) >= np.mean(still.iou) - 0.5  # the static world is the same warp


def test_moving_the_agents_carries_their_voxels_along_the_box_offsets():
    spec = OccupancySpec(grid_size=(10, 10, 2), voxel_size=1.0, point_cloud_range=(-5.0, -5.0, -1.0, 5.0, 5.0, 1.0))
    last = torch.full((1, 10, 10, 2), spec.free_class)
    last[0, 5, 5] = 4  # a car in the voxel column at (0.5, 0.5) m, ego (forward, left)
    last[0, 0, 0] = 11  # a road cell, which stays
    # Lidar = ego turned by -90 degrees (x right, y forward), as on the nuScenes car.
    lidar2ego = torch.tensor([[0.0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=torch.float64)
    box = torch.tensor([[-0.5, 0.5, 0.0, 1.0, 1.0, 1.0, 0.0]])  # lidar (x right, y forward): ego (0.5, 0.5)
    offsets = torch.tensor([[[0.0, 2.0], [-1.0, 0.0]] + [[0.0, 0.0]] * 4])  # 2 m forward, then 1 m left
    agents = {
        "boxes": box[None],
        "box_fut_trajs": offsets[None],
        "box_fut_masks": torch.tensor([[[1.0, 1, 0, 0, 0, 0]]]),  # its future ends after 2 steps
        "box_fut_yaws": torch.zeros(1, 1, 6),
        "valid": torch.tensor([[True]]),
    }
    moved = move_agents(last, agents, 3, spec, lidar2ego[None])  # one lidar mounting per sample
    assert moved.shape == (1, 3, 10, 10, 2)
    car = [torch.nonzero(moved[0, s, :, :, 0] == 4).tolist() for s in range(3)]
    assert car == [[[7, 5]], [[7, 6]], []]  # 2 voxels forward, then 1 left; then gone
    assert (moved[0, :, 0, 0] == 11).all() and (moved[0, :, 5, 5] == spec.free_class).all()


def test_constant_velocity_agents_repeat_their_last_observed_step():
    # The ego drives 1 m forward a frame (lidar = ego). A car 3 m ahead moves 2 m a frame: at the last
    # frame it stands 4 m ahead, having moved 2 m in that frame's axes. A cone appears at the last frame.
    ego2global = torch.eye(4).repeat(1, 2, 1, 1)
    ego2global[0, 1, 0, 3] = 1.0
    boxes = torch.zeros(1, 2, 2, 7)
    boxes[0, 0, 0, :2] = torch.tensor([3.0, 0.0])
    boxes[0, 1, 0, :2], boxes[0, 1, 1, :2] = torch.tensor([4.0, 0.0]), torch.tensor([-3.0, 2.0])
    trajs = torch.zeros(1, 2, 2, 6, 2)
    trajs[0, 0, 0, :, 0] = 2.0  # the true future of frame 0's car: 2 m a frame
    yaws = torch.zeros(1, 2, 2, 6)
    yaws[0, 0, 0, 0] = 0.1
    agents = {
        "boxes": boxes,
        "box_fut_trajs": trajs,
        "box_fut_masks": torch.ones(1, 2, 2, 6),
        "box_fut_yaws": yaws,
        "valid": torch.tensor([[[True, False], [True, True]]]),
    }
    last = observed_steps(agents, 2, ego2global, torch.eye(4))
    torch.testing.assert_close(last["box_fut_trajs"][0, 0], torch.tensor([[2.0, 0.0]] * 6))
    torch.testing.assert_close(last["box_fut_yaws"][0, 0], torch.full((6,), 0.1))
    assert (last["box_fut_trajs"][0, 1] == 0).all() and (last["box_fut_yaws"][0, 1] == 0).all()  # seen once
    assert torch.equal(last["boxes"], boxes[:, 1])
