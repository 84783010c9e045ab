"""Windows of consecutive frames from a scene index, as a torch ``Dataset``.

OccWorld's protocol (``dataset/dataset.py``): training draws one random window per scene per item,
``draws_per_scene`` times per epoch (OccWorld: 16 frames, 5 draws); evaluation takes every window of
11 frames (5 observed + 6 future) of every scene, in order.

A forecasting window also needs the frame after it: the last frame's ``rel_poses`` is the step to that
frame, and the planning target runs to it. Sequential windows therefore end one frame before their
scene does (``next_frame``), so no window is scored as if the ego stopped at the scene's end
(docs/evaluation.md); frame-wise uses such as reconstruction turn that off.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import InputError
from .cache import FrameCache
from .geometry import future_positions, step_yaws
from .index import BOX_FIELDS, SceneIndex, SceneRecord
from .occ3d import FIELDS, OccupancyFileError

__all__ = ["OccupancyWindows", "collate_windows", "frames_agents", "stack_agents"]

logger = logging.getLogger(__name__)


class OccupancyWindows(Dataset):
    """Windows of `window` frames with their masks, ego motion, commands and agent boxes.

    Args:
        index: a :class:`SceneIndex` or the folder / ``index.json`` it lives in.
        window: frames per sample.
        mode: ``"random"``: item i is a random window of scene ``i % scenes``, so each scene is drawn
            ``draws_per_scene`` times per epoch (training); ``"sequential"``: every window in order (evaluation).
        draws_per_scene: items per scene per epoch in random mode (OccWorld: 5).
        seed: random windows depend on (seed, epoch, item) only: reproducible with any worker count.
        cache: a folder for a decoded :class:`FrameCache` (built on first use), or None to read npz;
            it holds labels and masks, so `fields` still come from the frame files.
        skip_bad: drop the windows that touch an unreadable frame instead of raising; the frames and
            reasons are in :attr:`skipped`.
        next_frame: in sequential mode, keep only the windows whose next frame exists (forecasting and
            planning); False: every window, to the scene's last frame (reconstruction).
        occworld_windows: in sequential mode, exactly OccWorld's traverse (``nuScenesSceneDatasetLidarTraverse``
            with ``return_len = window + 1``): starts ``range(T - window - 1)``, so ``T - 12`` windows of 11
            frames per scene of T frames, one fewer than the default's ``T - 11`` (its last start unused).
        fields: per-voxel fields of the frames to load too (:data:`~occworlds.data.occ3d.FIELDS`: ``flow``,
            ``instance``), as targets; the index must list them (``index.fields``).

    Each item is a dict: ``occ`` (T, X, Y, Z) uint8, ``mask_camera`` / ``mask_lidar`` (T, X, Y, Z) bool,
    ``rel_poses`` (T, 2), ``rel_yaws`` (T,) the heading change that goes with each step
    (:func:`~occworlds.data.geometry.step_yaws`), ``commands`` (T, 3), ``ego2global`` and ``lidar2ego``
    (T, 4, 4) float64,
    ``ego_future`` (T, 6, 2) each frame's next 6 ego positions in its lidar frame
    (:func:`~occworlds.data.geometry.future_positions`) with ``ego_future_valid`` (T, 6) bool,
    ``scene``, ``start``, and
    ``agents``: the boxes of every frame padded to (T, N, ...) with a ``valid`` (T, N) mask (see
    :mod:`occworlds.data.index`), and the `fields` asked for: ``flow`` (T, X, Y, Z, C) float32 m/s,
    ``instance`` (T, X, Y, Z) int32.
    """

    def __init__(
        self,
        index: SceneIndex | str | Path,
        window: int,
        *,
        mode: Literal["random", "sequential"] = "random",
        draws_per_scene: int = 5,
        seed: int = 0,
        cache: str | Path | None = None,
        skip_bad: bool = False,
        next_frame: bool = True,
        occworld_windows: bool = False,
        fields: tuple[str, ...] = (),
    ) -> None:
        self.index = index if isinstance(index, SceneIndex) else SceneIndex.load(index)
        missing = sorted(set(fields) - set(self.index.fields))
        if missing:
            raise InputError(
                f"{self.index.root}'s frames carry no {missing} (they carry {list(self.index.fields) or 'no fields'}): "
                "regenerate synthetic data with this version, or convert a source that has them (OpenOcc: flow)."
            )
        self.fields = tuple(fields)
        if window < 1:
            raise InputError(f"window must be >= 1 frame, got {window}.")
        if mode not in ("random", "sequential"):
            raise InputError(f"mode must be 'random' or 'sequential', got {mode!r}.")
        self.window, self.mode, self.draws, self.seed, self.epoch = window, mode, draws_per_scene, seed, 0
        self.occworld_windows = occworld_windows
        # Whether every window has the frame after it (what the planning target needs).
        self.next_frame = mode == "sequential" and (next_frame or occworld_windows)
        self.cache = FrameCache(self.index, cache, skip_bad=skip_bad) if cache is not None else None
        bad = dict(self.cache.bad) if self.cache is not None else (self._scan() if skip_bad else {})
        self.skipped = [
            (str(self.index.frame_path(self.index.scenes[s], t)), why) for (s, t), why in sorted(bad.items())
        ]
        if self.skipped:
            logger.warning("skipping %d unreadable frame(s), e.g. %s", len(self.skipped), self.skipped[0][1])
        # The last start: training windows may end with their scene (as OccWorld's); evaluation windows
        # need the next frame's pose (see the module docstring); OccWorld's traverse stops one earlier.
        spare = 0 if mode == "random" else 2 if occworld_windows else int(next_frame)
        self.starts: list[tuple[int, list[int]]] = []  # (scene, valid window starts)
        self.dropped: list[tuple[str, str]] = []  # (scene, why it has no window)
        for s, scene in enumerate(self.index.scenes):
            last = len(scene) - window - spare
            starts = [t for t in range(last + 1) if not any((s, u) in bad for u in range(t, t + window))]
            if starts:
                self.starts.append((s, starts))
            elif last < 0:
                self.dropped.append((scene.name, f"{len(scene)} frames, a window needs {window + spare}"))
            else:
                self.dropped.append((scene.name, "every window touches an unreadable frame"))
        if self.dropped and self.starts:
            name, why = self.dropped[0]
            logger.warning("%d scene(s) have no window and are left out, e.g. %s (%s)", len(self.dropped), name, why)
        if not self.starts:
            after = f" (and the {spare} frame(s) an evaluation window needs after it)" if spare else ""
            raise InputError(
                f"No window of {window} frames{after} in {self.index.root}: its {len(self.index.scenes)} scene(s) "
                f"have at most {max((len(sc) for sc in self.index.scenes), default=0)} usable frames."
            )
        self.windows = [(s, t) for s, starts in self.starts for t in starts]
        global_from_lidar = [scene.arrays["ego2global"] @ scene.arrays["lidar2ego"] for scene in self.index.scenes]
        self.ego_future = [future_positions(poses) for poses in global_from_lidar]
        self.rel_yaws = [step_yaws(poses) for poses in global_from_lidar]

    def _scan(self) -> dict[tuple[int, int], str]:
        bad = {}
        for s, scene in enumerate(self.index.scenes):
            for t in range(len(scene)):
                try:
                    self._read_npz(s, t, t + 1)
                except OccupancyFileError as error:
                    bad[(s, t)] = str(error)
        return bad

    def set_epoch(self, epoch: int) -> None:
        """Random windows of another epoch (call before each epoch, as with a DistributedSampler)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.windows) if self.mode == "sequential" else self.draws * len(self.starts)

    def window_of(self, item: int) -> tuple[int, int]:
        """(scene, start) of an item."""
        if self.mode == "sequential":
            return self.windows[item]
        s, starts = self.starts[item % len(self.starts)]
        rng = np.random.default_rng([self.seed, self.epoch, item])
        return s, starts[int(rng.integers(len(starts)))]

    def _read_npz(self, s: int, start: int, stop: int, labels: bool = True) -> dict[str, np.ndarray]:
        scene = self.index.scenes[s]
        frames = [self.index.read_frame(scene, t, fields=self.fields, labels=labels) for t in range(start, stop)]
        return {k: np.stack([f[k] for f in frames]) for k in frames[0]}

    def __getitem__(self, item: int) -> dict[str, Any]:
        s, start = self.window_of(item)
        stop = start + self.window
        scene = self.index.scenes[s]
        if self.cache is None:
            frames = self._read_npz(s, start, stop)
        else:
            frames = self.cache.read(s, start, stop)
            if self.fields:  # the cache holds labels and masks: the fields come from the frame files
                frames |= self._read_npz(s, start, stop, labels=False)
        return {
            "occ": torch.from_numpy(frames["semantics"]),
            "mask_lidar": torch.from_numpy(frames["mask_lidar"]).bool(),
            "mask_camera": torch.from_numpy(frames["mask_camera"]).bool(),
            "rel_poses": torch.from_numpy(scene.arrays["rel_poses"][start:stop].astype(np.float32)),
            "rel_yaws": torch.from_numpy(self.rel_yaws[s][start:stop]),
            "commands": torch.from_numpy(scene.arrays["commands"][start:stop].astype(np.float32)),
            "ego2global": torch.from_numpy(scene.arrays["ego2global"][start:stop].astype(np.float64)),
            "lidar2ego": torch.from_numpy(scene.arrays["lidar2ego"][start:stop].astype(np.float64)),
            "ego_future": torch.from_numpy(self.ego_future[s][0][start:stop].astype(np.float32)),
            "ego_future_valid": torch.from_numpy(self.ego_future[s][1][start:stop]),
            "agents": frames_agents(scene, start, stop),
            **{k: torch.from_numpy(frames[k].astype(np.float32 if k == "flow" else np.int32)) for k in self.fields},
            "scene": scene.name,
            "start": start,
        }


def frames_agents(scene: SceneRecord, start: int, stop: int) -> dict[str, torch.Tensor]:
    """The boxes of a scene's frames ``start .. stop - 1``, each field (T, N, ...) padded to the most
    boxes of a frame, and ``valid`` (T, N) saying which are real."""
    boxes = [scene.boxes_of(t) for t in range(start, stop)]
    n = max((len(b["boxes"]) for b in boxes), default=0)
    agents = {k: np.zeros((stop - start, n, *scene.arrays[k].shape[1:]), scene.arrays[k].dtype) for k in BOX_FIELDS}
    valid = np.zeros((stop - start, n), bool)
    for t, b in enumerate(boxes):
        count = len(b["boxes"])
        valid[t, :count] = True
        for k in BOX_FIELDS:
            agents[k][t, :count] = b[k]
    return {**{k: torch.from_numpy(v) for k, v in agents.items()}, "valid": torch.from_numpy(valid)}


STACKED = (
    "occ",
    "mask_lidar",
    "mask_camera",
    "rel_poses",
    "rel_yaws",
    "commands",
    "ego2global",
    "lidar2ego",
    "ego_future",
    "ego_future_valid",
)


def collate_windows(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack windows into a batch; agents are padded to the largest count in the batch."""
    out: dict[str, Any] = {}
    for key in (*STACKED, *(k for k in FIELDS if k in samples[0])):
        out[key] = torch.stack([s[key] for s in samples])
    out["scene"] = [s["scene"] for s in samples]
    out["start"] = torch.tensor([s["start"] for s in samples])
    out["agents"] = stack_agents([s["agents"] for s in samples])
    return out


def stack_agents(windows: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The boxes of several windows (:func:`frames_agents`, each field (T, N_i, ...)) as one batch
    (B, T, N, ...), each padded with invalid boxes to the most of any."""
    n = max(w["valid"].shape[1] for w in windows)
    agents = {}
    for key in (*BOX_FIELDS, "valid"):
        padded = []
        for w in windows:
            x = w[key]
            pad = torch.zeros((x.shape[0], n - x.shape[1], *x.shape[2:]), dtype=x.dtype)
            padded.append(torch.cat([x, pad], 1))
        agents[key] = torch.stack(padded)
    return agents
