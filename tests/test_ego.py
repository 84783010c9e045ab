"""The ego state: steps with their turns, composed into the path they drive, and fed to a world model."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import toy_window

import occworlds
from occworlds.data import OccupancyWindows
from occworlds.data.geometry import future_positions, pose_matrix, step_yaws, yaw_matrix
from occworlds.ego import compose_steps, ego_steps, lidar_offset, to_ego_origin, to_next_frame
from occworlds.models import plan_regression_loss, plan_step_loss
from occworlds.models.ego_planner import EgoHistoryPlanner

SMALL = {"tokenizer": {"grid_size": [32, 32, 4]}}


def curve(frames: int = 12) -> np.ndarray:
    """global_from_lidar of a drive along a curve (turning faster and faster), the lidar turned 90
    degrees on the ego as on nuScenes' car."""
    heading = np.cumsum(np.linspace(0.0, 0.25, frames))
    xy = np.cumsum(np.stack([np.cos(heading), np.sin(heading)], -1) * 4.0, 0)
    lidar2ego = pose_matrix([0.9, 0.0, 1.8], yaw_matrix(np.pi / 2))
    return np.stack([pose_matrix([x, y, 0.0], yaw_matrix(h)) @ lidar2ego for (x, y), h in zip(xy, heading)])


def test_steps_with_their_turns_compose_into_the_exact_path():
    poses = curve()
    positions, _ = future_positions(poses)  # (T, 6, 2): each frame's exact next 6 origins
    turns = step_yaws(poses)
    steps = np.concatenate([positions[:, 0], turns[:, None]], 1)  # (T, 3): rel_poses and rel_yaws
    np.testing.assert_allclose(turns[:-1], np.diff(np.cumsum(np.linspace(0.0, 0.25, 12))), atol=1e-6)
    assert turns[-1] == 0  # the last frame has no next step
    for t in range(len(poses) - 6):
        window = torch.from_numpy(steps[t : t + 6])
        composed = compose_steps(window)
        np.testing.assert_allclose(composed[:, :2].numpy(), positions[t], atol=1e-9)
        np.testing.assert_allclose(composed[:, 2].numpy(), np.cumsum(turns[t : t + 6]), atol=1e-9)
        # OccWorld's (x, y) steps are summed without turning, which drifts on a curve
        summed = compose_steps(window[:, :2])
        torch.testing.assert_close(summed, window[:, :2].cumsum(0))
        assert np.abs(summed.numpy() - positions[t]).max() > 1.0


def test_the_lidar_steps_become_the_ego_origins_on_a_curve():
    """On a curve the lidar, 0.9 m ahead of the ego origin, drives another path: its composed steps,
    moved to the ego origin, are the ego's own motion (in the lidar's axes), and differ from it."""
    poses = curve()
    lidar2ego = torch.from_numpy(pose_matrix([0.9, 0.0, 1.8], yaw_matrix(np.pi / 2)))
    # 0.9 m ahead of the ego origin, which is along the lidar's -y here (curve()'s lidar is turned +90
    # degrees; nuScenes' LIDAR_TOP, turned -90, gives (0, +0.94))
    torch.testing.assert_close(lidar_offset(lidar2ego), torch.tensor([0.0, -0.9], dtype=torch.float64))
    positions, _ = future_positions(poses)
    steps = torch.from_numpy(np.concatenate([positions[:, 0], step_yaws(poses)[:, None]], 1))  # (T, 3)
    ego = poses @ np.linalg.inv(lidar2ego.numpy())  # global_from_ego
    axes = lidar2ego.numpy()[:3, :3].T  # ego axes -> lidar axes
    composed = compose_steps(steps[:6])
    moved = to_ego_origin(composed, lidar_offset(lidar2ego))
    for k in range(6):
        truth = axes @ (np.linalg.inv(ego[0]) @ ego[k + 1])[:3, 3]  # the ego origin's motion, lidar axes
        np.testing.assert_allclose(moved[k, :2].numpy(), truth[:2], atol=1e-9)
    assert (moved[:, :2] - composed[:, :2]).abs().max() > 0.1  # metres: the lidar's path is another
    assert torch.equal(moved[:, 2], composed[:, 2])
    assert torch.equal(to_ego_origin(composed[:, :2], lidar_offset(lidar2ego)), composed[:, :2])  # no turn


def test_dataset_windows_carry_the_turns_that_compose_into_their_future(synthetic):
    windows = OccupancyWindows(synthetic, 11, mode="sequential")
    turning = 0
    for item in (windows[i] for i in range(0, len(windows), 7)):
        steps = ego_steps(item, 3)  # (T, 3)
        assert steps.shape == (11, 3) and torch.equal(ego_steps(item, 2), item["rel_poses"])
        for t in range(11 - 6):
            if item["ego_future_valid"][t].all():
                composed = compose_steps(steps[t : t + 6].double())[:, :2].float()
                torch.testing.assert_close(composed, item["ego_future"][t], rtol=0, atol=1e-3)
        turning += int(item["rel_yaws"].abs().max() > 0.02)
    assert turning > 0  # the synthetic drives do turn


def test_ego_steps_refuse_other_widths():
    window = {"rel_poses": torch.zeros(4, 2), "rel_yaws": torch.zeros(4)}
    with pytest.raises(ValueError, match="pose_dims is 2 .* or 3"):
        ego_steps(window, 4)


def test_motion_compensation_turns_codes_as_the_ego_warp_turns_voxels():
    from occworlds.contract import OccupancySpec
    from occworlds.models.baselines import warp_occupancy

    X, Y = 40, 60  # not square: the turn must respect both extents
    spec = OccupancySpec.for_grid((X, Y, 1), voxel_size=0.4)
    occ = torch.randint(0, 17, (1, X // 4, Y // 4, 1), generator=torch.Generator().manual_seed(0))
    occ = occ.repeat_interleave(4, 1).repeat_interleave(4, 2)  # blocks of 4 x 4 voxels
    forward, left, yaw = 1.3, -0.7, 0.35  # frame t+1 in frame t, ego axes
    step = torch.eye(4, dtype=torch.float64)
    step[:3, :3] = torch.from_numpy(yaw_matrix(yaw))
    step[0, 3], step[1, 3] = forward, left
    warped = warp_occupancy(occ, step[None, None], spec, outside="edge")[0, 0, :, :, 0]
    ids = occ[:, None, None, :, :, 0].double()  # (1, 1, 1, X, Y)
    extent = (X * 0.4, Y * 0.4)
    for turn, agree in ((yaw, lambda a: a == 1.0), (-yaw, lambda a: a < 0.5)):
        rel_pose = torch.tensor([[[-left, forward, turn]]], dtype=torch.float64)  # lidar axes, then the turn
        moved = to_next_frame(ids, rel_pose, extent, mode="nearest")[0, 0, 0].long()
        assert agree((moved == warped).double().mean().item())


def test_the_plan_loss_counts_a_turn_error_as_metres_at_a_range():
    poses = torch.tensor([[[[1.0, 1.0, 0.1]], [[1.0, 1.0, 0.0]]]])  # (1, 2, 1, 3): one mode
    target = torch.tensor([[[1.0, 1.0, 0.0], [1.0, 1.0, 0.0]]])
    commands = torch.ones(1, 2, 1)
    # summed turn errors 0.1 at both frames, 20 m each: 2 + 2, over B * T = 2
    torch.testing.assert_close(plan_regression_loss(poses, target, commands, 20.0), torch.tensor(2.0))
    torch.testing.assert_close(plan_regression_loss(poses[..., :2], target[..., :2], commands), torch.tensor(0.0))


def test_the_step_loss_charges_each_step_once_and_only_its_commands_mode():
    poses = torch.tensor([[[[1.5, 1.0, 0.1], [9.0, 9.0, 9.0]], [[1.0, 1.0, 0.0], [9.0, 9.0, 9.0]]]])  # (1, 2, 2, 3)
    target = torch.tensor([[[1.0, 1.0, 0.0], [1.0, 1.0, 0.0]]])
    commands = torch.tensor([[[1.0, 0.0], [1.0, 0.0]]])  # mode 0 both times: mode 1's errors do not count
    # step 0 is off by 0.5 m and 0.1 rad (2 m at 20 m), step 1 is right: (0.5 + 2 + 0) / (B * T = 2)
    torch.testing.assert_close(plan_step_loss(poses, target, commands, 20.0), torch.tensor(1.25))
    # OccWorld's loss charges step 0's error again at step 1, where the summed position is still off
    assert plan_regression_loss(poses, target, commands, 20.0) > plan_step_loss(poses, target, commands, 20.0)


@pytest.mark.parametrize("name", ["occworld", "cascadeocc"])
def test_a_model_with_ego_yaw_reads_and_plans_turns(name):
    torch.manual_seed(0)
    model = occworlds.build_model(
        f"{name}-tiny", **SMALL, forecaster={"ego_yaw": True, "motion_compensation": True}, motion_prior=True
    ).eval()
    assert model.pose_dims == 3
    occ, poses, commands = toy_window(frames=7, pose_dims=3)
    out = model(occ, poses, commands)
    assert out.poses.shape == (1, 6, 3, 3)
    # Untrained, the motion prior repeats the last step, turn included: an arc, not a straight line.
    last = model.forecaster.pose_decoder[-1]
    torch.nn.init.zeros_(last.weight), torch.nn.init.zeros_(last.bias)
    poses[:, 2] = torch.tensor([0.0, 4.0, 0.2])
    forecast = model.forecast(occ[:, :3], poses[:, :3], commands, steps=4)
    torch.testing.assert_close(forecast.trajectory, compose_steps(poses[:, 2:3].expand(-1, 4, -1))[..., :2])
    assert forecast.trajectory[0, -1, 0] < -1.0  # turned left (counter-clockwise), toward -x
    with pytest.raises(ValueError, match=r"must have shape \(B, T, 3\).*ego_steps\(window, 3\)"):
        model(occ, poses[..., :2], commands)
    with pytest.raises(ValueError, match=r"future_poses must be \(1, 4, 3\)"):
        model.forecast(occ[:, :3], poses[:, :3], commands, steps=4, future_poses=poses[:, 3:7, :2])


@pytest.mark.parametrize("name", ["occworld", "cascadeocc"])
def test_a_dominant_copy_prior_turns_the_last_frame_with_the_ego(name):
    torch.manual_seed(0)
    model = occworlds.build_model(
        f"{name}-tiny",
        **SMALL,
        forecaster={"ego_yaw": True, "motion_compensation": True},
        copy_prior=True,
        copy_prior_gain=1e4,
    ).eval()
    occ, poses, commands = toy_window(frames=6, pose_dims=3)
    poses[:, 2] = torch.tensor([-2.0, 6.0, 0.4])  # 6 m ahead, 2 m to the right, turning left
    forecast = model.forecast(occ[:, :3], poses[:, :3], commands, steps=1)
    last = [t[:, -1:] for t in model.tokenizer.encode(occ[:, 2:3])]
    extent = model.forecaster.cfg.grid_extent
    for predicted, tokens in zip(forecast.tokens, last):
        turned = to_next_frame(tokens[:, :, None].float(), poses[:, 2:3], extent, mode="nearest")[:, :, 0]
        shifted = to_next_frame(tokens[:, :, None].float(), poses[:, 2:3, :2], extent, mode="nearest")[:, :, 0]
        assert torch.equal(predicted, turned.long())
        assert not torch.equal(predicted, shifted.long())  # the turn counts


# ---- the ego-history planner (ours) --------------------------------------------------------------
def test_the_ego_history_planner_changes_nothing_before_training():
    torch.manual_seed(0)
    plain = occworlds.build_model("occworld-tiny", **SMALL, motion_prior=True).eval()
    planned = occworlds.build_model("occworld-tiny", **SMALL, motion_prior=True, ego_history=4).eval()
    missing, unexpected = planned.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and all(k.startswith("ego_planner.") for k in missing)
    occ, poses, commands = toy_window(frames=7)
    a, b = (m.forecast(occ[:, :3], poses[:, :3], commands, steps=4) for m in (plain, planned))
    assert torch.equal(a.trajectory, b.trajectory) and torch.equal(a.occupancy, b.occupancy)


@pytest.mark.parametrize("steps", [1, 4])
def test_the_ego_history_planner_is_causal_and_runs_incrementally(steps):
    torch.manual_seed(0)
    planner = EgoHistoryPlanner(steps, pose_dims=3, num_modes=3)
    torch.nn.init.normal_(planner.net[-1].weight)
    poses, commands = torch.randn(2, 9, 3), torch.eye(3)[torch.randint(0, 3, (2, 9))]
    full = planner(poses, commands)
    assert full.shape == (2, 9, 3, 3)
    later = poses.clone()
    later[:, 5:] += 1.0
    torch.testing.assert_close(planner(later, commands)[:, :5], full[:, :5], rtol=0, atol=0)
    assert not torch.allclose(planner(later, commands)[:, 5:], full[:, 5:])
    slot: dict[str, torch.Tensor] = {}
    chunks = [planner(poses[:, a:b], commands[:, a:b], slot) for a, b in [(0, 3), (3, 4), (4, 9)]]
    torch.testing.assert_close(torch.cat(chunks, 1), full)


def test_the_ego_history_planner_learns_to_brake_where_constant_velocity_cannot():
    torch.manual_seed(0)
    planner = EgoHistoryPlanner(3, pose_dims=2, num_modes=1)
    # Egos braking at a constant rate: steps shrink by 0.3 m per frame, each from its own speed.
    speed = 3.0 + torch.rand(64, 1)
    forward = speed - 0.3 * torch.arange(8.0)  # (64, 8)
    poses, commands = torch.stack([torch.zeros_like(forward), forward], -1), torch.eye(3)[2].expand(64, 8, 3)
    optimizer = torch.optim.Adam(planner.parameters(), lr=3e-3)
    for _ in range(300):  # the motion prior's residual: the next step minus the current one
        error = planner(poses[:, :-1], commands[:, :-1])[:, 2:, 0] - (poses[:, 1:] - poses[:, :-1])[:, 2:]
        optimizer.zero_grad()
        error.abs().mean().backward()
        optimizer.step()
    assert error.abs().mean() < 0.1 * 0.3  # constant velocity misses each step by 0.3 m


def test_ego_history_must_not_be_negative():
    with pytest.raises(occworlds.config.ConfigError, match="ego_history"):
        occworlds.build_model("occworld-tiny", **SMALL, ego_history=-1)
