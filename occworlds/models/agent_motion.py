"""The other agents moved in a copied frame: along their boxes' futures, at the motion they were last
seen making, or by a flow field. What a copy of the last frame lacks and a world model must forecast;
the reference rows that move agents (:mod:`.baselines`), ``benchmarks/warp_ceiling.py`` and the world
model's voxel copy (``copy_agents``) use it."""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..contract import OccupancySpec
from ..tokenizers.motion import OCC3D_DYNAMIC

__all__ = [
    "AgentTracks",
    "movable_classes",
    "move_agents",
    "move_by_flow",
    "observed_steps",
    "observed_tracks",
    "with_futures",
]

FRAME_SECONDS = 0.5  # Occ3D-nuScenes' keyframes: 2 Hz
MATCH_METRES = 0.5  # an earlier box is the same agent where its future offsets land within this of it


def movable_classes(spec: OccupancySpec, device: torch.device | None = None) -> torch.Tensor:
    """(K,) bool: which of `spec`'s classes move (``OCC3D_DYNAMIC``), to index with class ids."""
    movable = torch.zeros(spec.num_classes, dtype=torch.bool, device=device)
    movable[list(OCC3D_DYNAMIC)] = True
    return movable


class AgentTracks(NamedTuple):
    """The agents of one frame and what the frames before it saw of them (:func:`observed_tracks`)."""

    agents: dict[str, torch.Tensor]  # that frame's box fields (B, N, ...) and ``valid`` (B, N)
    steps: torch.Tensor  # (B, N, K, 2) each observed step, the latest first, in that frame's lidar axes
    spins: torch.Tensor  # (B, N, K) the heading change of each step
    seen: torch.Tensor  # (B, N, K) bool: whether both ends of the step were seen


def observed_tracks(
    agents: dict[str, torch.Tensor], frame: int, ego2global: torch.Tensor, lidar2ego: torch.Tensor, history: int
) -> AgentTracks:
    """The agents of `frame` of a window and their last `history` steps, read from the boxes of the frames
    before it: past information only. An agent of frame ``frame - k`` is one of `frame` where its first
    k future offsets (its steps through the frames between, all observed) land within 0.5 m of it in
    `frame`'s lidar axes; a step with an end not seen is zero and not ``seen``. `agents`: the window's
    box fields (B, T, N, ...) and ``valid``; `ego2global`, `lidar2ego`: (B, T, 4, 4)."""
    now = {k: v[:, frame].clone() for k, v in agents.items()}
    B, N = now["valid"].shape
    lidar = ego2global.double() @ lidar2ego.double()  # (B, T, 4, 4): each frame's lidar pose
    # where each agent of `frame` stood k = 0 .. history frames earlier, in `frame`'s lidar axes
    device = now["boxes"].device
    where = torch.zeros(B, N, history + 1, 2, dtype=torch.float64, device=device)
    known = torch.zeros(B, N, history + 1, dtype=torch.bool, device=device)
    spins = torch.zeros(B, N, history, device=device)
    where[:, :, 0], known[:, :, 0] = now["boxes"][..., :2].double(), True
    for k in range(1, min(history, frame) + 1):
        earlier = frame - k
        for b in range(B):
            into = lidar[b, frame].inverse() @ lidar[b, earlier]  # frame `earlier`'s lidar axes into `frame`'s
            rotation, origin = into[:2, :2], into[:2, 3]
            alive = agents["valid"][b, earlier] & (agents["box_fut_masks"][b, earlier, :, :k] > 0).all(-1)
            start = agents["boxes"][b, earlier, alive, :2].double() @ rotation.T + origin  # (M, 2)
            if not len(start):
                continue
            landed = start + agents["box_fut_trajs"][b, earlier, alive, :k].double().sum(1) @ rotation.T
            gap, match = torch.cdist(where[b, :, 0], landed).min(1)  # (N,)
            found = gap < MATCH_METRES
            where[b, found, k], known[b, found, k] = start[match[found]], True
            spins[b, found, k - 1] = agents["box_fut_yaws"][b, earlier, alive, 0][match[found]].float()
    seen = known[..., :-1] & known[..., 1:]  # (B, N, K): step k - 1 .. k frames back
    steps = torch.where(seen[..., None], where[:, :, :-1] - where[:, :, 1:], 0.0).float()
    return AgentTracks(now, steps, torch.where(seen, spins, 0.0), seen)


def with_futures(
    agents: dict[str, torch.Tensor], offsets: torch.Tensor, spins: torch.Tensor
) -> dict[str, torch.Tensor]:
    """`agents` (box fields (B, N, ...)) with these futures: per-step offsets (B, N, S, 2) in their frame's
    lidar axes and heading changes (B, N, S), every step valid."""
    return {**agents, "box_fut_trajs": offsets, "box_fut_yaws": spins, "box_fut_masks": torch.ones_like(spins)}


def observed_steps(
    agents: dict[str, torch.Tensor], H: int, ego2global: torch.Tensor, lidar2ego: torch.Tensor
) -> dict[str, torch.Tensor]:
    """The agents of the last observed frame H - 1 with their futures replaced by their last observed
    step (:func:`observed_tracks`) repeated, its offset and heading change: past information only. An
    agent seen first at H - 1 stays where it is. `ego2global` and `lidar2ego` are the window's (B, T, 4, 4)."""
    tracks = observed_tracks(agents, H - 1, ego2global, lidar2ego, history=1)
    S = agents["box_fut_trajs"].shape[3]
    return with_futures(tracks.agents, tracks.steps.expand(-1, -1, S, -1), tracks.spins.expand(-1, -1, S))


def move_agents(
    last: torch.Tensor, agents: dict[str, torch.Tensor], steps: int, spec: OccupancySpec, lidar2ego: torch.Tensor
) -> torch.Tensor:
    """The last frame (B, X, Y, Z) at each of `steps` future steps with its agents moved -> (B, S, X, Y, Z).

    `agents`: that frame's boxes (B, N, 7: x, y, z, length, width, height, yaw, lidar frame) with
    ``box_fut_trajs`` (B, N, 6, 2) per-step offsets, ``box_fut_masks``, ``box_fut_yaws`` and ``valid``.
    Every voxel of a movable class (``OCC3D_DYNAMIC``) in a box's footprint (0.2 m margin) is taken out,
    and put back moved with its box: the summed offsets and heading changes, about the box's centre.
    An agent whose future ends is left out. The frame stays in the last frame's ego grid. `lidar2ego`:
    (B, 4, 4), each sample's lidar mounting.
    """
    B, X, Y = last.shape[:3]
    v, margin = spec.voxel_size, 0.2
    lo = torch.tensor(spec.point_cloud_range[:2], dtype=torch.float64)
    axes = [lo[d] + (torch.arange(n, dtype=torch.float64) + 0.5) * v for d, n in enumerate((X, Y))]
    centres = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1)  # (X, Y, 2) ego (forward, left)
    movable = movable_classes(spec)
    size = torch.tensor([X, Y])
    out = last[:, None].repeat(1, steps, 1, 1, 1)
    for b in range(B):
        rotation, origin = lidar2ego[b, :2, :2].double(), lidar2ego[b, :2, 3].double()
        turn = torch.atan2(rotation[1, 0], rotation[0, 0])  # lidar heading -> ego heading
        keep = agents["valid"][b]
        boxes = agents["boxes"][b][keep].double()
        centre = boxes[:, :2] @ rotation.T + origin  # (N, 2) ego
        heading = boxes[:, 6] + turn
        offset = agents["box_fut_trajs"][b][keep].double().cumsum(1) @ rotation.T  # (N, 6, 2) ego
        spin = agents["box_fut_yaws"][b][keep].double().cumsum(1)
        alive = agents["box_fut_masks"][b][keep].cumprod(1) > 0
        d = centres[None] - centre[:, None, None]  # (N, X, Y, 2)
        cos, sin = heading.cos()[:, None, None], heading.sin()[:, None, None]
        along, across = d[..., 0] * cos + d[..., 1] * sin, d[..., 1] * cos - d[..., 0] * sin
        inside = (along.abs() <= boxes[:, 3, None, None] / 2 + margin) & (
            across.abs() <= boxes[:, 4, None, None] / 2 + margin
        )
        member = inside[..., None] & movable[last[b].long()][None]  # (N, X, Y, Z)
        out[b] = last[b].masked_fill(member.any(0), spec.free_class)
        for i in range(len(boxes)):
            cells = member[i].nonzero()  # (K, 3)
            classes = last[b][cells[:, 0], cells[:, 1], cells[:, 2]]
            p = centres[cells[:, 0], cells[:, 1]] - centre[i]  # about the box's centre
            for s in torch.nonzero(alive[i])[:, 0].tolist():
                if s >= steps:
                    break
                c, n = spin[i, s].cos(), spin[i, s].sin()
                q = torch.stack([p[:, 0] * c - p[:, 1] * n, p[:, 0] * n + p[:, 1] * c], -1) + centre[i] + offset[i, s]
                ij = torch.floor((q - lo) / v).long()
                ok = ((ij >= 0) & (ij < size)).all(-1)
                out[b, s, ij[ok, 0], ij[ok, 1], cells[ok, 2]] = classes[ok]
    return out


def move_by_flow(last: torch.Tensor, flow: torch.Tensor, steps: int, spec: OccupancySpec) -> torch.Tensor:
    """The last frame (B, X, Y, Z) at each of `steps` future steps with the voxels of the movable classes
    (``OCC3D_DYNAMIC``) carried at their flow -> (B, S, X, Y, Z).

    `flow` (B, C, h, w): m/s along the frame's ego x and y on a grid of token columns (the flow head's,
    :class:`~occworlds.models.flow_head.FlowHead`); each voxel takes its column's, constant over the
    steps. A voxel is taken out and put back where its flow carries it by each step, to the nearest
    voxel; those carried out of the grid are left out. The frame stays in the last frame's ego grid.
    """
    B, X, Y = last.shape[:3]
    h, w = flow.shape[-2:]
    movable = movable_classes(spec, last.device)
    size = torch.tensor([X, Y], device=last.device)
    out = last[:, None].repeat(1, steps, 1, 1, 1)
    for b in range(B):
        member = movable[last[b].long()]  # (X, Y, Z)
        cells = member.nonzero()  # (K, 3)
        classes = last[b][member]
        velocity = flow[b, :2, cells[:, 0] * h // X, cells[:, 1] * w // Y].T.double()  # (K, 2) m/s
        out[b] = last[b].masked_fill(member, spec.free_class)
        for s in range(steps):
            shift = velocity * (FRAME_SECONDS * (s + 1)) / spec.voxel_size  # voxels
            ij = torch.floor(cells[:, :2] + 0.5 + shift).long()  # from each voxel's centre
            ok = ((ij >= 0) & (ij < size)).all(-1)
            out[b, s, ij[ok, 0], ij[ok, 1], cells[ok, 2]] = classes[ok]
    return out
