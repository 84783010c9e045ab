"""The latent forecaster (DOME / OccFM-style): its noise schedules, its latents, its world model, the extra."""

from __future__ import annotations

import sys

import pytest
import torch
from conftest import needs_diffusers, toy_window

import occworlds
from occworlds.config import ConfigError
from occworlds.forecasters.noise import NoiseSchedule
from occworlds.tokenizers import TokenScale

SMALL = {"width": 16, "context_layers": 1, "denoiser_layers": 1, "num_heads": 2}
SCALES = (TokenScale(grid=(4, 4), codebook_size=16, code_dim=8),)


def latent(**fields):
    return occworlds.build("forecaster", {"type": "latent-dit", **SMALL, **fields}, scales=SCALES)


def point_mass_denoiser(schedule: NoiseSchedule, x0: torch.Tensor):
    """The exact prediction for data that is always `x0`: what a perfect network would output."""

    def denoise(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        t = t.view(-1, *[1] * (x.dim() - 1))
        if schedule.is_flow:  # x = (1 - s) x0 + s e, velocity e - x0 = (x - x0) / s
            return (x - x0) / (t / schedule.num_train_timesteps)
        alpha_bar = schedule.scheduler.alphas_cumprod[t.long()].to(x.dtype)
        a, s = alpha_bar.sqrt(), (1 - alpha_bar).sqrt()  # x = a x0 + s e
        noise = (x - a * x0) / s
        return {"epsilon": noise, "v_prediction": a * noise - s * x0, "sample": x0.expand_as(x)}[schedule.prediction]

    return denoise


@needs_diffusers
@pytest.mark.parametrize(
    "name, options",
    [
        ("flow-euler", {}),
        ("flow-heun", {}),
        ("ddim", {"prediction_type": "v_prediction"}),
        ("ddim", {"prediction_type": "epsilon"}),
        ("dpm-solver", {"prediction_type": "v_prediction"}),
    ],
)
def test_sampling_with_a_perfect_denoiser_lands_on_the_data(name, options):
    """The adapter's timestep and prediction conventions agree with the scheduler's: integrating a
    perfect prediction from any noise ends at the data."""
    schedule = NoiseSchedule(name, options)
    x0 = torch.randn(3, 5, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    noise = torch.randn(3, 5, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    out = schedule.sample(point_mass_denoiser(schedule, x0), noise, steps=8)
    torch.testing.assert_close(out, x0, atol=1e-4, rtol=0)


@needs_diffusers
@pytest.mark.parametrize("name, options", [("flow-euler", {}), ("ddim", {"prediction_type": "v_prediction"})])
def test_a_training_pair_is_the_data_at_a_noise_level_and_the_perfect_prediction(name, options):
    schedule = NoiseSchedule(name, options, timestep_sampling="logit-normal")
    torch.manual_seed(0)
    x0 = torch.randn(64, 3)
    noisy, t, target = schedule.training_pair(x0)
    assert noisy.shape == target.shape == x0.shape and t.shape == (64,)
    assert t.min() >= 0 and t.max() <= schedule.num_train_timesteps
    torch.testing.assert_close(target, point_mass_denoiser(schedule, x0)(noisy, t), atol=1e-4, rtol=1e-4)


@needs_diffusers
def test_an_unknown_scheduler_names_the_choices():
    with pytest.raises(ConfigError, match="flow-euler"):
        latent(scheduler="euler-ancestral")


def test_without_diffusers_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "diffusers", None)  # import diffusers now raises ImportError
    with pytest.raises(ImportError, match=r"occworlds\[diffusion\]"):
        NoiseSchedule("flow-euler")


@needs_diffusers
def test_the_latent_normalization_is_measured_once_in_training_and_saved(tmp_path):
    torch.manual_seed(0)
    model = latent().train()
    codes = [torch.randn(2, 3, 8, 4, 4)]
    targets = [3 + 2 * torch.randn(2, 3, 8, 4, 4)]
    poses, commands = torch.randn(2, 3, 2), torch.eye(3)[[2, 2, 2]].expand(2, 3, 3)
    model.denoising_loss(codes, targets, poses, commands)
    shift = model.latent_shift.clone()
    assert model.calibrated and shift.mean().item() == pytest.approx(3, abs=0.5)
    assert model.latent_scale.mean().item() == pytest.approx(2, abs=0.5)
    model.denoising_loss(codes, [t + 10 for t in targets], poses, commands)  # a later batch changes nothing
    assert torch.equal(model.latent_shift, shift)
    loaded = occworlds.from_pretrained(model.save_pretrained(tmp_path / "latent"))
    assert torch.equal(loaded.latent_shift, shift) and loaded.calibrated


@needs_diffusers
def test_a_temperature_samples_and_zero_does_not():
    torch.manual_seed(0)
    sampling, deterministic = latent(sample_temperature=1.0).eval(), latent().eval()
    for p in sampling.parameters():  # a denoiser whose output depends on its input
        p.data.normal_(0, 0.2)
    deterministic.load_state_dict(sampling.state_dict())
    codes, poses, commands = [torch.randn(1, 2, 8, 4, 4)], torch.randn(1, 2, 2), torch.eye(3)[[2, 2]][None]
    with torch.no_grad():
        a, b = (sampling(codes, poses, commands).latents[0] for _ in range(2))
        c, d = (deterministic(codes, poses, commands).latents[0] for _ in range(2))
    assert not torch.equal(a, b) and torch.equal(c, d)


def _latent_world_model(**fields):
    return occworlds.build_model("latent-flow-tiny", tokenizer={"grid_size": [16, 16, 4]}, **fields)


@needs_diffusers
def test_the_world_model_reads_latents_as_the_nearest_codes():
    torch.manual_seed(0)
    model = _latent_world_model().eval()
    occ, poses, commands = toy_window((16, 16, 4), frames=3)
    codes = model.tokenizer.embed(model.tokenizer.encode(occ))
    with torch.no_grad():
        out = model.predict(codes, poses, commands, guide=lambda k, logits: logits)
        latents = model.forecaster(codes, poses, commands).latents
    book = model.tokenizer.codebooks()[0]
    nearest = torch.cdist(latents[0].movedim(2, -1).reshape(-1, book.shape[1]), book).argmin(-1)
    assert torch.equal(out.logits[0].argmax(2).flatten(), nearest)


@needs_diffusers
def test_token_options_are_refused_with_the_fix():
    with pytest.raises(ConfigError, match="copy_prior, soft_labels and flow_head"):
        _latent_world_model(copy_prior=True)


@needs_diffusers
def test_the_gt_trajectory_setting_feeds_the_true_steps():
    """Rollouts fed the planned steps as future_poses equal planned rollouts; other steps change them."""
    torch.manual_seed(0)
    model = _latent_world_model().eval()
    occ, poses, commands = toy_window((16, 16, 4), frames=6)
    for p in model.forecaster.parameters():  # an untrained DiT outputs zeros: make the steps matter
        p.data.normal_(0, 0.2)
    planned = model.forecast(occ[:, :3], poses[:, :3], commands, steps=3)
    chosen = (planned.poses * planned.commands[..., None]).sum(2)  # (B, S, 2) the steps it fed itself
    same = model.forecast(occ[:, :3], poses[:, :3], commands, steps=3, future_poses=chosen)
    other = model.forecast(occ[:, :3], poses[:, :3], commands, steps=3, future_poses=chosen + 5.0)
    assert all(torch.equal(a, b) for a, b in zip(planned.tokens, same.tokens))
    assert not torch.equal(planned.tokens[0][:, 1:], other.tokens[0][:, 1:])  # the first step is fed no future
    assert torch.equal(planned.tokens[0][:, 0], other.tokens[0][:, 0])
    with pytest.raises(ValueError, match="future_poses must be"):
        model.forecast(occ[:, :3], poses[:, :3], commands, steps=3, future_poses=chosen[:, :2])
