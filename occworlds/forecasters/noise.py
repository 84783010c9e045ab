"""Noise schedules and samplers of the latent forecasters, from Hugging Face ``diffusers`` (an optional extra)::

    pip install "occworlds[diffusion]"

One :class:`NoiseSchedule` serves both families a config can name: flow matching (rectified flow,
``x_s = (1 - s) x_0 + s e``, the network predicting the velocity ``e - x_0``; Lipman et al. 2023,
as OccFM) and diffusion (DDPM's variance-preserving noise, as DOME, with the prediction type its
scheduler is configured with). Training draws a noise level and the regression target; sampling
integrates from noise to a latent with the scheduler's own ``step``. Schedulers are named through
:data:`SCHEDULERS`, never by import path.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Literal

import torch

from ..errors import InputError, MissingExtraError

__all__ = ["DEFAULT_OPTIONS", "INSTALL", "SCHEDULERS", "NoiseSchedule"]

INSTALL = 'pip install "occworlds[diffusion]"'

# Our name -> the diffusers scheduler class. "flow-*" integrate a velocity field, the others denoise.
SCHEDULERS: dict[str, str] = {
    "flow-euler": "FlowMatchEulerDiscreteScheduler",
    "flow-heun": "FlowMatchHeunDiscreteScheduler",
    "ddim": "DDIMScheduler",
    "ddpm": "DDPMScheduler",
    "dpm-solver": "DPMSolverMultistepScheduler",
}

# Latents are not images in [-1, 1]: the DDPM samplers must not clip their x0 estimate (diffusers'
# default), as latent diffusion sets too. Options given in a config win.
DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {"ddim": {"clip_sample": False}, "ddpm": {"clip_sample": False}}

Denoiser = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x, timesteps (N,)) -> prediction like x


def _diffusers() -> Any:
    try:
        import diffusers
    except ImportError as error:  # the core install does not need it
        raise MissingExtraError(
            f"The latent forecasters take their noise schedules from diffusers: {INSTALL}."
        ) from error
    return diffusers


class NoiseSchedule:
    """A diffusers scheduler named in :data:`SCHEDULERS`, built with `options` (its config fields).

    `timestep_sampling` is how training draws flow-matching noise levels: ``uniform`` in [0, 1], or
    ``logit-normal`` (Esser et al. 2024, SD3), which favours the middle; diffusion draws its integer
    timesteps uniformly, as DDPM.
    """

    def __init__(
        self,
        name: str,
        options: Mapping[str, Any] | None = None,
        timestep_sampling: Literal["uniform", "logit-normal"] = "uniform",
    ) -> None:
        if name not in SCHEDULERS:
            raise InputError(f"Unknown scheduler {name!r}; choose one of {sorted(SCHEDULERS)}.")
        self.name, self.timestep_sampling = name, timestep_sampling
        options = {**DEFAULT_OPTIONS.get(name, {}), **(options or {})}
        self.scheduler = getattr(_diffusers(), SCHEDULERS[name])(**options)
        self.is_flow = name.startswith("flow-")
        self.prediction = "velocity" if self.is_flow else self.scheduler.config.prediction_type
        self.num_train_timesteps: int = self.scheduler.config.num_train_timesteps

    def training_pair(self, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A noisy version of every sample of `x0` (N, ...) at a random level: (noisy, timesteps (N,),
        the target the network regresses), drawn from the global RNG."""
        noise = torch.randn_like(x0)
        n = x0.shape[0]
        if self.is_flow:
            u = torch.rand(n, device=x0.device)
            if self.timestep_sampling == "logit-normal":
                u = torch.randn(n, device=x0.device).sigmoid()
            s = u.view(n, *[1] * (x0.dim() - 1)).to(x0.dtype)
            # diffusers' flow-matching convention: sigma 1 is pure noise, and step() adds
            # (sigma_next - sigma) * velocity, so the velocity is d x / d sigma = noise - x0.
            return (1 - s) * x0 + s * noise, u * self.num_train_timesteps, noise - x0
        t = torch.randint(0, self.num_train_timesteps, (n,), device=x0.device)
        noisy = self.scheduler.add_noise(x0, noise, t)
        if self.prediction == "v_prediction":
            target = self.scheduler.get_velocity(x0, noise, t)
        else:
            target = noise if self.prediction == "epsilon" else x0  # "sample"
        return noisy, t.to(x0.dtype), target

    def sample(self, denoise: Denoiser, noise: torch.Tensor, steps: int) -> torch.Tensor:
        """Integrate from `noise` (N, ...) to a sample in `steps` scheduler steps; ``denoise(x, t)``
        returns the network's prediction at timesteps t (N,)."""
        scheduler = type(self.scheduler).from_config(self.scheduler.config)  # its own step counter
        scheduler.set_timesteps(steps, device=noise.device)
        x = noise * getattr(scheduler, "init_noise_sigma", 1.0)
        for t in scheduler.timesteps:
            scaled = scheduler.scale_model_input(x, t) if hasattr(scheduler, "scale_model_input") else x
            timesteps = t.to(x.dtype).expand(x.shape[0])
            x = scheduler.step(denoise(scaled, timesteps), t, x).prev_sample
        return x
