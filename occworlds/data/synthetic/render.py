"""Voxelizing a synthetic frame in the ego frame, and what a sensor on the ego can see of it.

Each frame comes with its agents' per-voxel **flow** (metres per second along the frame's ego x and y:
the motion of the point of the agent in that voxel over the next 0.5 s, turning included, the last
frame's over the previous 0.5 s; 0 wherever nothing moves) and **instance** ids (the agent's number in
its scene, from 1; 0 for the static world), as OpenOcc's frames carry flow and Cam4DOcc instances.

The grid is Occ3D's: ego frame (x forward, y left, z up), voxel (i, j, k) centred at
``((i + 0.5) v - X v / 2, (j + 0.5) v - Y v / 2)``; the ground surface is the top of layer k = 0, so
layer k >= 1 spans heights ``[(k - 1) v, k v]`` above the ground, as the drivable surface of the real
Occ3D frames sits at k = 0. The ego vehicle itself is not in the grid (Occ3D removes it).

Visibility is line of sight from a sensor: voxels behind occupied ones, seen from the sensor, are
unobserved. Columns are swept in rings of increasing distance; every occupied voxel blocks the
bins of an (azimuth, elevation) table that its extent covers (a vertical run of occupied voxels blocks as
one), and a voxel is visible if the bin of
the face it shows the sensor (its top when below the sensor, its bottom when above) was not blocked
by a nearer ring.
"""

from __future__ import annotations

import numpy as np

from .traffic import AgentTrack
from .world import NONE, StaticWorld

__all__ = ["render_frame", "visibility"]

FREE = 17


def _grid_centres(grid: tuple[int, int, int], voxel: float) -> tuple[np.ndarray, np.ndarray]:
    X, Y, _ = grid
    return (np.arange(X) + 0.5) * voxel - X * voxel / 2, (np.arange(Y) + 0.5) * voxel - Y * voxel / 2


def render_frame(
    world: StaticWorld,
    ego_xy: np.ndarray,
    ego_yaw: float,
    agents: list[tuple[AgentTrack, int]],
    grid: tuple[int, int, int],
    voxel: float,
    frame_seconds: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The world around the ego: (X, Y, Z) uint8 semantics, (X, Y, Z, 2) float32 flow and (X, Y, Z)
    uint16 instance ids (see the module docstring). `agents` are (track, frame) pairs, numbered from 1
    in their order; `frame_seconds` is the time between a track's frames."""
    X, Y, Z = grid
    xs, ys = _grid_centres(grid, voxel)
    c, s = np.cos(ego_yaw), np.sin(ego_yaw)
    sem = np.full(grid, FREE, np.uint8)
    flow = np.zeros((*grid, 2), np.float32)
    instance = np.zeros(grid, np.uint16)

    # Static world, sampled 2 x 2 times per cell so that thin poles and kerbs never fall between samples.
    offsets = np.array([-0.25, 0.25]) * voxel
    sub_x = (xs[:, None] + offsets[None]).reshape(-1)  # (2X,)
    sub_y = (ys[:, None] + offsets[None]).reshape(-1)
    wx = ego_xy[0] + c * sub_x[:, None] - s * sub_y[None, :]
    wy = ego_xy[1] + s * sub_x[:, None] + c * sub_y[None, :]
    n = world.ground.shape[0]
    ri = np.clip(((wx - world.origin) / world.res).astype(np.int64), 0, n - 1)
    rj = np.clip(((wy - world.origin) / world.res).astype(np.int64), 0, n - 1)
    ground = world.ground[ri, rj].reshape(X, 2, Y, 2)
    sem[:, :, 0] = ground[:, 0, :, 0]
    top = world.obj_top[ri, rj].reshape(X, 2, Y, 2).transpose(0, 2, 1, 3).reshape(X, Y, 4)
    bottom = world.obj_bottom[ri, rj].reshape(X, 2, Y, 2).transpose(0, 2, 1, 3).reshape(X, Y, 4)
    cls = world.obj_class[ri, rj].reshape(X, 2, Y, 2).transpose(0, 2, 1, 3).reshape(X, Y, 4)
    pick = np.where(cls == NONE, -1.0, top).argmax(-1)[..., None]  # the tallest object among the samples
    top, bottom, cls = (np.take_along_axis(a, pick, -1)[..., 0] for a in (top, bottom, cls))
    centres = (np.arange(1, Z) - 0.5) * voxel  # heights of layers 1..Z-1
    inside = (
        (centres[None, None] >= bottom[..., None]) & (centres[None, None] <= top[..., None]) & (cls[..., None] != NONE)
    )
    layers = sem[:, :, 1:]
    layers[inside] = np.broadcast_to(cls[..., None], inside.shape)[inside]

    # Agents: oriented boxes standing on the ground.
    reach = np.hypot(X, Y) * voxel / 2 + 10

    def in_ego(xy: np.ndarray) -> np.ndarray:
        rel = xy - ego_xy
        return np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])

    for number, (track, t) in enumerate(agents, 1):
        if np.hypot(*(track.xy[t] - ego_xy)) > reach:
            continue
        centre = in_ego(track.xy[t])
        heading = track.yaw[t] - ego_yaw
        length, width, height = track.size
        r = np.hypot(length, width) / 2
        i0, i1 = np.searchsorted(xs, centre[0] - r), np.searchsorted(xs, centre[0] + r)
        j0, j1 = np.searchsorted(ys, centre[1] - r), np.searchsorted(ys, centre[1] + r)
        if i0 >= i1 or j0 >= j1:
            continue
        dx, dy = xs[i0:i1, None] - centre[0], ys[None, j0:j1] - centre[1]
        along = dx * np.cos(heading) + dy * np.sin(heading)
        across = -dx * np.sin(heading) + dy * np.cos(heading)
        footprint = (np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)
        levels = max(1, min(Z - 1, round(height / voxel)))
        sem[i0:i1, j0:j1, 1 : levels + 1][footprint] = track.cls
        instance[i0:i1, j0:j1, 1 : levels + 1][footprint] = number
        # Where the agent's point in each voxel goes: the same body coordinates at the other frame.
        other = t + 1 if t + 1 < len(track.xy) else t - 1
        if other < 0:
            continue
        body = np.stack([along[footprint], across[footprint]], -1)  # (N, 2) in the agent's own axes
        turn = track.yaw[other] - ego_yaw
        there = in_ego(track.xy[other]) + body @ np.array([[np.cos(turn), np.sin(turn)], [-np.sin(turn), np.cos(turn)]])
        here = centre + np.stack(np.broadcast_arrays(dx, dy), -1)[footprint]
        velocity = (there - here) / (frame_seconds * (other - t))  # (N, 2) m/s in the ego frame
        flow[i0:i1, j0:j1, 1 : levels + 1][footprint] = velocity[:, None, :]
    return sem, flow, instance


def visibility(
    occupied: np.ndarray,
    voxel: float,
    sensor: tuple[float, float, float],
    *,
    azimuth_bins: int = 1080,
    elevation_bins: int = 128,
    rings_per_sweep: int = 2,
) -> np.ndarray:
    """(X, Y, Z) bool: voxels in line of sight of `sensor` (x, y in the ego frame, height above ground).

    `rings_per_sweep` rings of ``voxel`` metres are processed together: voxels closer together than
    that along a ray do not hide each other.
    """
    X, Y, Z = occupied.shape
    xs, ys = _grid_centres((X, Y, Z), voxel)
    dx, dy = xs[:, None] - sensor[0], ys[None, :] - sensor[1]
    r = np.maximum(np.hypot(dx, dy), 1e-3)
    az = np.arctan2(dy, dx)
    z_lo = (np.arange(Z) - 1) * voxel - sensor[2]  # voxel bottoms / tops relative to the sensor height
    z_hi = z_lo + voxel
    # What the sensor sees of a voxel: its top face when below the sensor, its bottom face when above.
    z_seen = np.where(z_hi <= 0, z_hi, np.where(z_lo >= 0, z_lo, 0.0))

    def az_bin(a: np.ndarray, rounding: np.ufunc = np.floor) -> np.ndarray:
        return rounding((a + np.pi) / (2 * np.pi) * azimuth_bins).astype(np.int64)

    def el_bin(e: np.ndarray, rounding: np.ufunc = np.floor) -> np.ndarray:
        return np.clip(rounding((e + np.pi / 2) / np.pi * elevation_bins).astype(np.int64), 0, elevation_bins)

    # A voxel blocks the bins that its angular extent covers entirely, and is tested at the bin of the
    # face it shows the sensor; so a surface never hides its own continuation a little farther away.
    half = np.arctan2(voxel * 0.5, r)  # angular half-width of a cell seen from the sensor
    a_centre = az_bin(az) % azimuth_bins
    a_lo, a_hi = az_bin(az - half, np.ceil), az_bin(az + half) - 1
    e_centre = np.minimum(el_bin(np.arctan2(z_seen[None, None], r[..., None])), elevation_bins - 1)
    e_lo = el_bin(np.arctan2(z_lo[None, None], r[..., None]), np.ceil)
    e_hi = el_bin(np.arctan2(z_hi[None, None], r[..., None])) - 1

    ring = (r / (voxel * rings_per_sweep)).astype(np.int64)
    order = np.argsort(ring, axis=None, kind="stable")
    bounds = np.searchsorted(ring.reshape(-1)[order], np.arange(ring.max() + 2))
    blocked = np.zeros((azimuth_bins, elevation_bins), bool)
    visible = np.zeros((X, Y, Z), bool)
    flat_occ = occupied.reshape(X * Y, Z)
    for d in range(ring.max() + 1):
        cells = order[bounds[d] : bounds[d + 1]]
        if not len(cells):
            continue
        ci, cj = np.unravel_index(cells, (X, Y))
        visible[ci, cj] = ~blocked[a_centre[ci, cj][:, None], e_centre[ci, cj]]
        occ = flat_occ[cells]
        if not occ.any():
            continue
        # Vertical runs of occupied voxels block as one: a wall of voxels each narrower than a bin still blocks.
        padded = np.pad(occ, ((0, 0), (1, 1)))
        n_idx, k_start = np.nonzero(padded[:, 1:-1] & ~padded[:, :-2])
        _, k_end = np.nonzero(padded[:, 1:-1] & ~padded[:, 2:])
        a0, a1 = a_lo[ci, cj][n_idx], a_hi[ci, cj][n_idx]
        e0, e1 = e_lo[ci[n_idx], cj[n_idx], k_start], e_hi[ci[n_idx], cj[n_idx], k_end]
        keep = (a1 >= a0) & (e1 >= e0)  # extents narrower than a bin block nothing
        a0, a1, e0, e1 = a0[keep], a1[keep], e0[keep], e1[keep]
        width = elevation_bins + 1
        corners, signs = [], []
        for sel, lo, hi in _split_wrapped(a0, a1, azimuth_bins):  # corners of a 2D difference table
            lo_e, hi_e = e0[sel], e1[sel] + 1
            corners += [lo * width + lo_e, lo * width + hi_e, (hi + 1) * width + lo_e, (hi + 1) * width + hi_e]
            signs += [np.ones(len(sel)), -np.ones(len(sel)), -np.ones(len(sel)), np.ones(len(sel))]
        diff = np.bincount(np.concatenate(corners), np.concatenate(signs), minlength=(azimuth_bins + 1) * width)
        diff = diff.astype(np.int32).reshape(azimuth_bins + 1, width)
        blocked |= diff.cumsum(0, dtype=np.int32).cumsum(1, dtype=np.int32)[:azimuth_bins, :elevation_bins] > 0
    return visible


def _split_wrapped(a0: np.ndarray, a1: np.ndarray, bins: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Azimuth ranges [a0, a1] that may wrap around, as in-range pieces (selection, lo, hi)."""
    inside = (a0 >= 0) & (a1 < bins)
    pieces = [(np.nonzero(inside)[0], a0[inside], a1[inside])]
    for wrapped, shift in ((a0 < 0, bins), (a1 >= bins, -bins)):
        idx = np.nonzero(wrapped)[0]
        if len(idx):
            lo, hi = a0[idx], a1[idx]
            if shift > 0:  # [a0 + bins, bins - 1] and [0, a1]
                pieces += [(idx, lo + bins, np.full(len(idx), bins - 1)), (idx, np.zeros(len(idx), np.int64), hi)]
            else:  # [a0, bins - 1] and [0, a1 - bins]
                pieces += [(idx, lo, np.full(len(idx), bins - 1)), (idx, np.zeros(len(idx), np.int64), hi - bins)]
    return pieces
