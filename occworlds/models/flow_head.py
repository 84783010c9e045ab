"""The flow head: how a frame's agents move into the next frame, per token, learned from per-voxel flow.

Synthetic-v1 and OpenOcc give every voxel of a moving agent its velocity (``flow``, m/s along the
frame's ego x and y: :mod:`occworlds.data.occ3d`; synthetic-v1's is the motion over the next 0.5 s).
With ``flow_head`` on, the world model learns it as a second target (the auxiliary flow task of
DFIT-OccWorld and D2-World, on our tokens): from the codes of frames t-1 and t and the forecaster's
prediction of frame t+1, a small convolutional head reads frame t's flow on the finest token grid, the
motion that takes frame t into the prediction. Its loss reaches the forecaster through the prediction, so the
tokens it forecasts must say what moves; a forecast returns the flow of the frame before each frame
it forecasts (:attr:`~occworlds.models.world_model.Forecast.flow`).
"""

from __future__ import annotations

import torch
from einops import rearrange
from torch import nn

__all__ = ["FlowHead", "flow_loss", "token_flow"]


class FlowHead(nn.Module):
    """(the codes of frames t-1 and t, the expected codes of frame t+1) -> frame t's flow per token.

    Frame t-1 shows the motion already made (an agent's last step: what constant velocity repeats),
    the prediction the motion the forecaster makes; the expected codes are the codebook's vectors
    weighted by its probabilities, so the head reads the whole prediction (and passes gradient to it),
    not only its argmax. Before a sequence's first frame, frame 0 stands in for frame -1 (no motion seen).
    """

    def __init__(self, code_dim: int, channels: int = 64, components: int = 2) -> None:
        super().__init__()
        self.components = components  # C: the flow's axes (ego x and y)
        self.norm = nn.LayerNorm(3 * code_dim)
        self.net = nn.Sequential(
            nn.Conv2d(3 * code_dim, channels, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(channels, components, 1),
        )
        nn.init.zeros_(self.net[-1].weight)  # an untrained head says nothing moves: the static world's flow
        nn.init.zeros_(self.net[-1].bias)

    def forward(
        self, previous: torch.Tensor, codes: torch.Tensor, logits: torch.Tensor, codebook: torch.Tensor
    ) -> torch.Tensor:
        """codes ``(B, T, D, h, w)`` of frames t-1 (`previous`) and t, logits ``(B, T, V, h, w)`` of frames
        t+1 over a ``(V, D)`` codebook -> flow ``(B, T, C, h, w)`` of frames t, m/s."""
        expected = torch.einsum("btvhw,vd->btdhw", logits.float().softmax(2), codebook.float())
        x = rearrange(torch.cat([previous.float(), codes.float(), expected], 2), "b t d h w -> (b t) h w d")
        # Each token's vectors normalised: codebooks differ in norm by 100x between tokenizers and scales.
        x = self.norm(x).to(self.net[0].weight.dtype)
        flow = self.net(rearrange(x, "n h w d -> n d h w"))
        return rearrange(flow, "(b t) c h w -> b t c h w", b=codes.shape[0])


def token_flow(flow: torch.Tensor, grid: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-voxel flow ``(B, T, X, Y, Z, C)`` -> the mean flow of each token's moving voxels ``(B, T, C, h, w)``
    and which tokens hold a moving voxel ``(B, T, h, w)`` bool, on a token grid of (h, w) columns.

    A voxel moves where its flow is not zero; a token without one gets zero, the static world's flow.
    """
    h, w = grid
    columns = rearrange(flow.float(), "b t (h p) (w q) z c -> b t h w (p q z) c", h=h, w=w)
    moving = columns.abs().amax(-1) > 0  # (B, T, h, w, voxels)
    count = moving.sum(-1)  # (B, T, h, w)
    mean = (columns * moving[..., None]).sum(-2) / count.clamp_min(1)[..., None]
    return rearrange(mean, "b t h w c -> b t c h w"), count > 0


def flow_loss(predicted: torch.Tensor, target: torch.Tensor, moving: torch.Tensor) -> torch.Tensor:
    """Squared end-point error ``(B, T, C, h, w)`` in (m/s)^2, the mean over the tokens that hold a moving
    voxel plus the mean over those that do not: agents cover a few tokens of a scene, and a plain mean
    would let the head learn that nothing moves.

    Squared, not L1: from the zero flow an untrained head gives, an L1 error's gradient has the same size
    on every token, and the many still tokens held the head at zero (trained alone for 400 steps on
    synthetic-v1 it learnt nothing; with the squared error it did, docs/history.md)."""
    error = (predicted.float() - target).square().sum(2)  # (B, T, h, w)
    terms = [error[where].mean() for where in (moving, ~moving) if where.any()]
    return torch.stack(terms).sum()
