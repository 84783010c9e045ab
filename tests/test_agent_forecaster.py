"""The other agents forecast from their boxes: the tracks read from the observed frames, the forecaster,
its loss, its fit on the training boxes, and the world model that moves the copied agents along it."""

from __future__ import annotations

import math

import pytest
import torch

import occworlds
from occworlds.config import ConfigError
from occworlds.contract import OccupancySpec
from occworlds.data import OccupancyWindows, collate_windows
from occworlds.ego import ego_steps
from occworlds.errors import InputError
from occworlds.evaluation import _observed_part
from occworlds.models.agent_forecaster import AgentForecaster, AgentModes, agent_loss
from occworlds.models.agent_motion import AgentTracks, observed_steps, observed_tracks, with_futures
from occworlds.train import TrainingError
from occworlds.train.agent_fit import fit_agent_forecaster

CAR = 4  # Occ3D's car, a movable class (occworlds.tokenizers.motion.OCC3D_DYNAMIC)


def _window(positions: list[list[tuple[float, float] | None]], yaw: float = 0.0) -> dict:
    """A window's agents, frame by frame, from each agent's position per frame (None: not there), on an
    ego standing still: its fields (1, T, N, ...) and identity poses (1, T, 4, 4). Each box's futures are
    its next positions' steps, as the data writes them."""
    T, N = len(positions[0]), len(positions)
    boxes = torch.zeros(1, T, N, 7)
    trajs, masks = torch.zeros(1, T, N, 6, 2), torch.zeros(1, T, N, 6)
    valid = torch.zeros(1, T, N, dtype=torch.bool)
    for n, track in enumerate(positions):
        for t, here in enumerate(track):
            if here is None:
                continue
            valid[0, t, n] = True
            boxes[0, t, n] = torch.tensor([*here, 0.8, 4.0, 1.8, 1.6, yaw])
            for s in range(6):
                ahead = track[t + s + 1] if t + s + 1 < T else None
                before = track[t + s]
                if ahead is None or before is None:
                    break
                trajs[0, t, n, s] = torch.tensor(ahead) - torch.tensor(before)
                masks[0, t, n, s] = 1.0
    agents = {
        "boxes": boxes,
        "box_classes": torch.full((1, T, N), CAR),
        "box_fut_trajs": trajs,
        "box_fut_masks": masks,
        "box_fut_yaws": torch.zeros(1, T, N, 6),
        "valid": valid,
    }
    eye = torch.eye(4).expand(1, T, 4, 4)
    return {"agents": agents, "ego2global": eye, "lidar2ego": eye}


def test_tracks_read_each_agents_last_steps_through_the_boxes_of_the_frames_before():
    """Steps latest first; an agent seen only from frame 3 has its earlier steps unseen and zero."""
    speeding = [(float(x), 0.0) for x in (0, 1, 3, 6, 10)]  # steps 1, 2, 3, 4 m
    late = [None, None, None, (20.0, 5.0), (20.0, 6.5)]
    window = _window([speeding, late])
    tracks = observed_tracks(window["agents"], 4, window["ego2global"], window["lidar2ego"], history=3)
    assert tracks.steps.shape == (1, 2, 3, 2)
    torch.testing.assert_close(tracks.steps[0, 0], torch.tensor([[4.0, 0.0], [3.0, 0.0], [2.0, 0.0]]))
    assert tracks.seen[0, 0].tolist() == [True, True, True]
    torch.testing.assert_close(tracks.steps[0, 1, 0], torch.tensor([0.0, 1.5]))
    assert tracks.seen[0, 1].tolist() == [True, False, False]
    assert tracks.steps[0, 1, 1:].abs().sum() == 0
    # the first frame has no past; the last step repeated is observed_steps' future
    first = observed_tracks(window["agents"], 0, window["ego2global"], window["lidar2ego"], history=3)
    assert not first.seen.any()
    repeated = observed_steps(window["agents"], 5, window["ego2global"], window["lidar2ego"])
    torch.testing.assert_close(repeated["box_fut_trajs"][0, 0], torch.tensor([[4.0, 0.0]] * 6))


def test_tracks_read_the_steps_in_the_last_frames_axes_from_a_moving_ego():
    """The ego drives 2 m a frame along x, an agent ahead 3 m a frame: in each frame's lidar axes the
    box comes 1 m further a frame, its futures (as the data writes them) are its world steps, and its
    tracked steps, in the last frame's axes, are the world's 3 m."""
    T = 5
    window = _window([[(10.0 + t, 0.0) for t in range(T)]])  # where each frame's lidar sees it
    window["agents"]["box_fut_trajs"][0, :, 0] = torch.tensor([3.0, 0.0])  # its world motion, each frame's axes
    window["agents"]["box_fut_masks"][0, :, 0] = 1.0
    ego = torch.eye(4).repeat(1, T, 1, 1)
    ego[0, :, 0, 3] = 2.0 * torch.arange(T)
    tracks = observed_tracks(window["agents"], 4, ego, window["lidar2ego"], history=4)
    assert tracks.seen.all()
    torch.testing.assert_close(tracks.steps[0, 0], torch.tensor([[3.0, 0.0]] * 4))
    # read as if the ego stood still, the boxes do not land on each other: no step is seen
    assert not observed_tracks(window["agents"], 4, window["ego2global"], window["lidar2ego"], history=4).seen.any()


def _tracks(batch: int = 64, seed: int = 0) -> tuple[AgentTracks, dict]:
    """Cars accelerating (or braking) at a constant rate and turning at a constant rate: their last 4
    steps and their next 6, in the lidar axes of the present frame, headings spread around."""
    g = torch.Generator().manual_seed(seed)
    N = batch
    speed = 2 + 8 * torch.rand(N, generator=g)  # m/s
    accel = -2 + 4 * torch.rand(N, generator=g)  # m/s^2
    rate = -0.4 + 0.8 * torch.rand(N, generator=g)  # rad/s
    heading = 2 * math.pi * torch.rand(N, generator=g)
    dt, steps = 0.5, []
    for k in range(-4, 6):  # step k: from frame k to k + 1 (0: the present frame)
        v = (speed + accel * dt * (k + 0.5)).clamp(min=0)
        angle = heading + rate * dt * (k + 0.5)
        steps.append(torch.stack([v * dt * angle.cos(), v * dt * angle.sin()], -1))
    past, future = torch.stack(steps[:4][::-1], 1), torch.stack(steps[4:], 1)  # (N, 4, 2) latest first, (N, 6, 2)
    boxes = torch.zeros(1, N, 7)
    boxes[0, :, 3:6] = torch.tensor([4.0, 1.8, 1.6])
    boxes[0, :, 6] = heading
    agents = {"boxes": boxes, "box_classes": torch.full((1, N), CAR), "valid": torch.ones(1, N, dtype=torch.bool)}
    spins = torch.full((1, N, 4), 1.0) * (rate * dt)[None, :, None]
    tracks = AgentTracks(agents, past[None], spins, torch.ones(1, N, 4, dtype=torch.bool))
    truth = with_futures(agents, future[None], (rate * dt)[None, :, None].expand(-1, -1, 6))
    return tracks, truth


def test_an_untrained_forecaster_repeats_the_last_step_and_training_makes_it_better():
    tracks, truth = _tracks()
    forecaster = AgentForecaster(history=4, num_classes=18)
    start = forecaster(tracks)  # the likeliest mode: the first, while the scores are all zero
    repeated = with_futures(
        tracks.agents, tracks.steps[:, :, :1].expand(-1, -1, 6, -1), tracks.spins[..., :1].expand(-1, -1, 6)
    )
    torch.testing.assert_close(start["box_fut_trajs"], repeated["box_fut_trajs"], atol=1e-5, rtol=0)
    torch.testing.assert_close(start["box_fut_yaws"], repeated["box_fut_yaws"])
    modes = forecaster.modes(tracks)
    assert modes.offsets.shape == (1, 64, 3, 6, 2) and modes.logits.shape == (1, 64, 3)
    assert (modes.offsets[:, :, 1:] - modes.offsets[:, :, :1]).abs().amax() > 0.1  # the other modes start apart
    optimizer = torch.optim.AdamW(forecaster.parameters(), lr=3e-3)
    before = agent_loss(AgentModes(*(m[:, :, :1] for m in modes)), truth)  # the last step's error
    torch.manual_seed(0)
    for step in range(300):
        batch, target = _tracks(seed=step + 1)
        loss = agent_loss(forecaster.modes(batch), target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    after = forecaster(tracks)  # cars it never saw, the likeliest mode
    assert agent_loss(_modes(after), truth) < 0.5 * before, (float(before), float(agent_loss(_modes(after), truth)))


def test_the_agent_loss_is_the_best_modes_displacement_and_heading_error_and_the_scores_cross_entropy():
    _, truth = _tracks(batch=2)
    off = with_futures(truth, truth["box_fut_trajs"] + torch.tensor([0.3, 0.4]), truth["box_fut_yaws"])
    # the summed offsets are 0.5 m off after one step, 1.0 after two, ...: the mean of 0.5 x (1 .. 6)
    torch.testing.assert_close(agent_loss(_modes(off), truth), torch.tensor(0.5 * 3.5))
    # a second, exact mode is the best one: no error, and the scores' cross-entropy (log 2 at equal scores)
    both = AgentModes(*(torch.cat([a, b], 2) for a, b in zip(_modes(off), _modes(truth))))
    torch.testing.assert_close(agent_loss(both, truth, score_weight=1.0), torch.tensor(math.log(2.0)))
    truth["box_fut_masks"][0, 1, 2:] = 0.0  # the second agent leaves the data after 2 steps
    truth["valid"][0, 0] = False  # the first is padding
    torch.testing.assert_close(agent_loss(_modes(off), truth), torch.tensor(0.5 * 1.5))
    truth["valid"][:] = False
    assert agent_loss(_modes(off), truth) == 0


def _model(spec: OccupancySpec, **options) -> occworlds.models.WorldModel:
    extent = [n * spec.voxel_size for n in spec.grid_size[:2]]
    parts = {
        "tokenizer": {"grid_size": list(spec.grid_size)},
        "forecaster": {"grid_extent": extent, "motion_compensation": True, "ego_yaw": True},
    }
    model = occworlds.build_model("occworld-tiny", agent_forecaster=True, voxel_copy=True, **parts, **options)
    model.occupancy = spec
    return model


def test_the_forecaster_is_fit_on_the_training_boxes_deterministically_and_left_frozen(synthetic):
    """Fit on the boxes of the windows alone, it forecasts the agents of frames it was fit on better than
    their last step does; the same seed fits the same weights."""
    index = OccupancyWindows(synthetic, 11, mode="sequential").index

    def fitted(seed: int, steps: int = 50) -> AgentForecaster:
        torch.manual_seed(0)
        forecaster = AgentForecaster(history=4, num_classes=18)
        fit_agent_forecaster(forecaster, index, steps=steps, frames=11, seed=seed)
        return forecaster

    once, again, other = fitted(seed=0), fitted(seed=0), fitted(seed=1)
    assert all(torch.equal(a, b) for a, b in zip(once.state_dict().values(), again.state_dict().values()))
    assert not torch.equal(once.out.weight, other.out.weight)
    forecaster = fitted(seed=0, steps=2000)
    assert not any(p.requires_grad for p in forecaster.parameters()) and not forecaster.training
    windows = OccupancyWindows(synthetic, 11, mode="sequential")
    batch = collate_windows([windows[i] for i in range(0, len(windows), 9)])
    tracks = observed_tracks(batch["agents"], 4, batch["ego2global"], batch["lidar2ego"], 4)
    truth = {k: v[:, 4] for k, v in batch["agents"].items()}
    truth["valid"] &= truth["box_fut_trajs"].norm(dim=-1).sum(-1) > 0.5  # the agents that move
    repeated = observed_steps(batch["agents"], 5, batch["ego2global"], batch["lidar2ego"])
    errors = [agent_loss(_modes(f), truth) for f in (forecaster(tracks), repeated)]
    assert errors[0] < 0.95 * errors[1], errors
    with pytest.raises(TrainingError, match="no scene of .* has 99 frames.*a shorter data.window"):
        fit_agent_forecaster(forecaster, index, steps=1, frames=99)


def _modes(futures: dict) -> AgentModes:
    """One forecast as the only mode of each agent."""
    B, N = futures["box_fut_yaws"].shape[:2]
    return AgentModes(futures["box_fut_trajs"][:, :, None], futures["box_fut_yaws"][:, :, None], torch.zeros(B, N, 1))


def test_copy_agents_forecast_moves_the_copied_agents_along_the_forecasters_forecast(synthetic, tmp_path):
    """Untrained, the forecast is the last step repeated: nearly the voxels of copy_agents='last_step'
    (the same motion, up to the rounding of a turn into the agent's axes and back); saved and loaded,
    the forecaster gives the same forecast."""
    windows = OccupancyWindows(synthetic, 11, mode="sequential")
    spec = OccupancySpec.from_grid(windows.index.grid)
    torch.manual_seed(0)
    model = _model(spec, voxel_copy_origin="ego", copy_prior=True, copy_prior_gain=1e4).eval()  # keeps every token
    batch = collate_windows([windows[0], windows[40]])
    H, poses = 5, ego_steps(batch, 3)
    history = {key: _observed_part(batch[key], H) for key in occworlds.models.world_model.OBSERVED_INPUTS}
    args = (batch["occ"][:, :H].long(), poses[:, :H], batch["commands"], 6)
    copies = [{}, {"copy_agents": "last_step"}, {"copy_agents": "forecast"}]
    still, last_step, forecast = model.forecast_copies(*args, copies=copies, future_poses=poses[:, H:], **history)
    assert (forecast.occupancy != still.occupancy).sum() > 100  # the agents moved
    assert (forecast.occupancy != last_step.occupancy).float().mean() < 1e-4
    occworlds.save_pretrained(model, tmp_path / "model")
    loaded = occworlds.from_pretrained(tmp_path / "model").eval()
    for name, value in model.agent_forecaster.state_dict().items():
        assert torch.equal(loaded.agent_forecaster.state_dict()[name], value), name
    with pytest.raises(InputError, match="copy_agents='forecast'.* reads the observed frames' agents, ego2global"):
        loaded.forecast_copies(*args, copies=[copies[-1]], future_poses=poses[:, H:], lidar2ego=history["lidar2ego"])


def test_copy_agents_forecast_needs_the_forecaster_and_a_history():
    with pytest.raises(ConfigError, match="copy_agents='forecast' moves the agents along the agent forecaster"):
        occworlds.build_model("occworld-tiny", voxel_copy=True, copy_agents="forecast")
    for wrong in ({"agent_history": 0}, {"agent_modes": 0}):
        with pytest.raises(ConfigError, match=r"agent_history \(observed steps\) and agent_modes .* >= 1"):
            occworlds.build_model("occworld-tiny", agent_forecaster=True, **wrong)
