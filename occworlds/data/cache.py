"""A decoded frame cache: every scene's frames as uint8 memory maps, built once from the npz files.

Decoding three compressed arrays per frame costs more than a small model's step; the cache turns a
window read into a memory-mapped slice. Per scene ``s`` the cache folder holds
``{s:05d}.semantics.npy`` ``(T, X, Y, Z)`` and ``{s:05d}.masks.npy`` ``(T, 2, X, Y, ceil(Z / 8))`` (lidar and
camera masks, bit-packed along Z), plus ``manifest.json``, which records the source files' sizes and
modification times so that a changed scene is rebuilt.
"""

from __future__ import annotations

import json
import logging
import uuid
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from .._io import atomic_write
from .index import SceneIndex
from .occ3d import OccupancyFileError

__all__ = ["FrameCache"]

logger = logging.getLogger(__name__)
CACHE_VERSION = 1


def _stamp(path: Path) -> list[int]:
    stat = path.stat()
    return [stat.st_size, stat.st_mtime_ns]


class FrameCache:
    """Memory-mapped decoded frames of a :class:`SceneIndex`, built (or refreshed) on construction.

    With ``skip_bad=True`` an unreadable frame is recorded in :attr:`bad` (scene, frame -> reason)
    instead of raising; its cached content is all free and unobserved.
    """

    def __init__(self, index: SceneIndex, folder: str | Path, *, skip_bad: bool = False, progress: bool = True) -> None:
        self.index, self.folder = index, Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        manifest_path = self.folder / "manifest.json"
        old = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
        if old.get("version") != CACHE_VERSION or old.get("grid") != list(index.grid_size):
            old = {}
        scenes: dict[str, Any] = {}
        self.bad: dict[tuple[int, int], str] = {}
        stale = []
        for s, _scene in enumerate(index.scenes):
            entry = self._describe(s)
            previous = old.get("scenes", {}).get(str(s))
            files_ok = (self.folder / f"{s:05d}.semantics.npy").is_file() and (
                self.folder / f"{s:05d}.masks.npy"
            ).is_file()
            if (
                previous
                and files_ok
                and previous["frames"] == entry["frames"]
                and previous["stamps"] == entry["stamps"]
            ):
                scenes[str(s)] = previous
            else:
                stale.append(s)
        for s in tqdm(stale, desc="caching scenes", unit="scene", disable=not progress or not stale):
            scenes[str(s)] = self._build(s, skip_bad)
        for s, entry in scenes.items():
            for t, reason in entry.get("bad", {}).items():
                self.bad[(int(s), int(t))] = reason
        manifest = {"version": CACHE_VERSION, "grid": list(index.grid_size), "scenes": scenes}
        atomic_write(manifest_path, lambda tmp: tmp.write_text(json.dumps(manifest)))

    def _describe(self, s: int) -> dict[str, Any]:
        scene = self.index.scenes[s]
        paths = [self.index.frame_path(scene, t) for t in range(len(scene))]
        return {"frames": [str(p) for p in paths], "stamps": [_stamp(p) if p.exists() else None for p in paths]}

    def _build(self, s: int, skip_bad: bool) -> dict[str, Any]:
        scene, grid = self.index.scenes[s], self.index.grid_size
        T, (X, Y, Z) = len(scene), grid
        packed_z = (Z + 7) // 8
        # Temporary names of this build alone: two trainings may fill one cache at once (reproduce.py --jobs).
        tmp = {kind: self.folder / f".{s:05d}.{kind}.{uuid.uuid4().hex}.tmp.npy" for kind in ("semantics", "masks")}
        semantics = np.lib.format.open_memmap(tmp["semantics"], "w+", np.uint8, (T, X, Y, Z))
        masks = np.lib.format.open_memmap(tmp["masks"], "w+", np.uint8, (T, 2, X, Y, packed_z))
        entry = self._describe(s)
        bad = {}
        free = self.index.grid["free_class"]
        try:
            for t in range(T):
                try:
                    frame = self.index.read_frame(scene, t)
                except OccupancyFileError as error:
                    if not skip_bad:
                        raise
                    bad[str(t)] = str(error)
                    semantics[t], masks[t] = free, 0
                    continue
                semantics[t] = frame["semantics"]
                masks[t, 0] = np.packbits(frame["mask_lidar"].astype(bool), axis=-1)
                masks[t, 1] = np.packbits(frame["mask_camera"].astype(bool), axis=-1)
            semantics.flush()
            masks.flush()
            del semantics, masks
        except BaseException:  # a frame that cannot be read leaves no temporary files behind
            for path in tmp.values():
                path.unlink(missing_ok=True)
            raise
        for kind, path in tmp.items():
            path.replace(self.folder / f"{s:05d}.{kind}.npy")
        entry["bad"] = bad
        return entry

    def read(self, s: int, start: int, stop: int) -> dict[str, np.ndarray]:
        """Frames [start, stop) of scene s: semantics, mask_lidar, mask_camera, each (n, X, Y, Z) uint8."""
        if s not in self._maps:  # opened lazily, so that DataLoader workers each map their own
            self._maps[s] = (
                np.load(self.folder / f"{s:05d}.semantics.npy", mmap_mode="r"),
                np.load(self.folder / f"{s:05d}.masks.npy", mmap_mode="r"),
            )
        semantics, masks = self._maps[s]
        Z = semantics.shape[-1]
        bits = np.unpackbits(np.asarray(masks[start:stop]), axis=-1)[..., :Z]
        return {"semantics": np.array(semantics[start:stop]), "mask_lidar": bits[:, 0], "mask_camera": bits[:, 1]}

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_maps": {}}  # memory maps do not travel to worker processes
