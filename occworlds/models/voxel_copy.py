"""The ``voxel_copy`` forecast (ours, off in OccWorld): what the forecast keeps of the frame before is
copied voxel for voxel rather than decoded (docs/design-decisions.md, "What does the forecast keep")."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange

from ..ego import compose_steps, move_ids, to_ego_origin

__all__ = ["copy_kept_voxels"]


def copy_kept_voxels(
    last: torch.Tensor,
    decoded: torch.Tensor,
    tokens: list[torch.Tensor],
    steps: torch.Tensor,
    extent: tuple[float, float],
    offset: torch.Tensor | None = None,
    movable: torch.Tensor | None = None,
) -> torch.Tensor:
    """The last observed frame ``(B, X, Y, Z)`` (or, its agents moved, that frame as it would be at each
    forecast step ``(B, S, X, Y, Z)``, still in its own grid), the decoded forecast ``(B, S, X, Y, Z)``, the tokens of
    the last observed and the S forecast frames on the grids that decide ``[(B, 1 + S, h_k, w_k)]``
    (``WorldModel.forecast`` gives those of the finest grid) and the ego step into each forecast frame
    ``(B, S, P)``, on a grid of `extent` metres -> the forecast ``(B, S, X, Y, Z)``.

    Where every given grid's token is the previous frame's moved by the step (what the copy prior
    proposes), the voxels under it are copied; elsewhere they are the decoded ones. A copied voxel is
    read from the frame where it was last observed or decoded, moved into this one in a single
    resampling by the composed steps: moving it frame by frame would round to the nearest voxel at
    every step. `offset` ``(B, 2)``: where the lidar sits from the ego origin (:func:`~occworlds.ego.lidar_offset`),
    when the steps are the lidar's and the copy should move the ego-centred grid by the ego origin's
    (:func:`~occworlds.ego.to_ego_origin`); None moves it by the steps as they are. `movable` (K,) bool,
    which classes move: given, only those come from the decoding; every other voxel takes the class the
    observed frame moved into this one gives it, unless one of the two is of a movable class
    (``voxel_copy_static``).
    """
    X, Y = decoded.shape[2:4]
    kept = torch.ones_like(decoded[..., 0], dtype=torch.bool)  # (B, S, X, Y)
    for ids in tokens:
        same = ids[:, 1:] == move_ids(ids[:, :-1, None], steps, extent)[:, :, 0]  # (B, S, h_k, w_k)
        kept &= F.interpolate(same.float(), size=(X, Y), mode="nearest").bool()  # a coarse grid may not divide X
    if last.dim() == decoded.dim() - 1:
        last = last[:, None].expand_as(decoded)
    # (B, S, Z, X, Y): the observed frame as at each step, and the decoded frames; heights as channels for move_ids
    observed, decoded_columns = (rearrange(f, "b s x y z -> b s z x y") for f in (last, decoded))
    # The voxels move with the ego-centred grid; the tokens were compared as the forecaster moves them.
    moves = steps if offset is None else to_ego_origin(steps, offset[:, None])
    source = torch.zeros_like(kept[:, 0], dtype=torch.long)  # (B, X, Y): which frame a column is read from
    frames = []
    for s in range(decoded.shape[1]):
        source = move_ids(source[:, None, None], moves[:, s : s + 1], extent)[:, 0, 0]
        source = torch.where(kept[:, s], source, s + 1)
        # Frame j (0: observed, 1..: decoded) moved into frame s by steps j .. s at once; the observed one
        # always: the static world of voxel_copy_static is it too.
        observed_here = _moved_into(observed[:, s : s + 1], moves[:, : s + 1], extent)  # (B, X, Y, Z)
        frame = torch.where((source == 0)[..., None], observed_here, decoded[:, s])
        for j in range(1, s + 1):
            here = source == j
            if here.any():
                columns = _moved_into(decoded_columns[:, j - 1 : j], moves[:, j : s + 1], extent)
                frame = torch.where(here[..., None], columns, frame)
        if movable is not None:  # the static world as observed: the decoding adds what moves
            frame = torch.where(movable[frame] | movable[observed_here], frame, observed_here)
        frames.append(frame)
    return torch.stack(frames, 1)


def _moved_into(columns: torch.Tensor, steps: torch.Tensor, extent: tuple[float, float]) -> torch.Tensor:
    """A frame's columns ``(B, 1, Z, X, Y)`` moved by the ego `steps` ``(B, k, P)`` composed, into the frame
    after the last of them -> ``(B, X, Y, Z)``."""
    moved = move_ids(columns, compose_steps(steps)[:, -1:], extent)
    return rearrange(moved, "b 1 z x y -> b x y z")
