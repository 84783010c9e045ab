"""Named, versioned synthetic benchmarks: a fixed grid, seed and scene split, so that every run of a
comparison trains and evaluates on the same frames, and a change of the generator is noticed.

    occworlds data benchmark synthetic-v1 --out data/synthetic-v1     # train/ and val/

A benchmark's ``fingerprint`` is the sha256 of every frame's semantics as this version generates
them; generating it elsewhere checks that fingerprint, so a table made on ``synthetic-v1`` is only
ever compared with tables made on the same frames.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from .._io import atomic_folder, check_output
from .._utils import did_you_mean, shell_command
from ..errors import OccworldsError
from .index import SceneIndex
from .synthetic import SynthConfig, synthesize

__all__ = ["BENCHMARKS", "BenchmarkError", "SyntheticBenchmark", "get_benchmark"]

MANIFEST = "benchmark.json"


class BenchmarkError(OccworldsError, ValueError):
    """A benchmark folder that is missing, of another benchmark, or not the frames it should hold."""


@dataclass(frozen=True)
class SyntheticBenchmark:
    """A frozen synthetic benchmark: the world's settings, its seeds and sizes, and how to build it again."""

    name: str
    grid_size: tuple[int, int, int]
    train_scenes: int  # scenes 0 .. train_scenes - 1
    val_scenes: int
    val_first_scene: int  # validation scenes are numbered from here: other cities than training's
    frames: int = 40  # per scene, 20 s at 2 Hz as nuScenes
    seed: int = 0
    fingerprint: str | None = None  # sha256 of all frames' semantics; None: not pinned (e.g. a smoke size)

    def splits(self) -> dict[str, tuple[int, int]]:
        """split -> (first scene, number of scenes)."""
        return {"train": (0, self.train_scenes), "val": (self.val_first_scene, self.val_scenes)}

    def resized(self, **changes: object) -> SyntheticBenchmark:
        """The same benchmark at another size (scenes, frames), no longer pinned to the fingerprint."""
        return replace(self, fingerprint=None, **changes)

    def generate(self, root: str | Path, *, overwrite: bool = False, progress: bool = True) -> Path:
        """Write ``root/train``, ``root/val`` and ``root/benchmark.json``, all at once (beside `root`, then
        renamed into place; a `root` with content is replaced only with `overwrite`); raise, writing
        nothing, if the frames differ from the pinned fingerprint."""
        root = check_output(Path(root), overwrite=overwrite, what="benchmark")
        config = SynthConfig(grid_size=self.grid_size, frames=self.frames)
        with atomic_folder(root) as tmp:
            for split, (first, count) in self.splits().items():
                synthesize(tmp / split, count, seed=self.seed, config=config, first_scene=first, progress=progress)
            digest = fingerprint(tmp)
            if self.fingerprint is not None and digest != self.fingerprint:
                raise BenchmarkError(
                    f"The frames generated for {self.name} have sha256 {digest}, the benchmark's are "
                    f"{self.fingerprint}: this version of the synthetic world (or of numpy) draws other scenes, so "
                    "results on them cannot be compared with tables made on the published benchmark."
                )
            manifest = {"benchmark": asdict(self), "fingerprint": digest}
            (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))
        return root

    def check(self, root: str | Path) -> Path:
        """Raise unless `root` holds this benchmark as :meth:`generate` wrote it; return `root`."""
        root = Path(root)
        hint = f"generate it with `{shell_command('occworlds', 'data', 'benchmark', self.name, '--out', root)}`"
        path = root / MANIFEST
        if not path.is_file():
            raise BenchmarkError(f"{root} holds no benchmark ({MANIFEST} is missing): {hint}.")
        manifest = json.loads(path.read_text())
        expected = json.loads(json.dumps(asdict(self)))  # tuples as JSON lists, as written
        differ = sorted(k for k in expected if k != "fingerprint" and manifest["benchmark"].get(k) != expected[k])
        if differ:
            raise BenchmarkError(f"{root} holds another benchmark than {self.name} (differs in {differ}): {hint}.")
        if self.fingerprint is not None and manifest["fingerprint"] != self.fingerprint:
            raise BenchmarkError(f"{root} holds other frames than {self.name}'s (sha256 differs): {hint}.")
        return root


def fingerprint(root: str | Path) -> str:
    """sha256 over the semantics of every frame of the splits under `root`, in index order."""
    digest = hashlib.sha256()
    for split in ("train", "val"):
        index = SceneIndex.load(Path(root) / split)
        for scene in index.scenes:
            for t in range(len(scene)):
                digest.update(index.read_frame(scene, t)["semantics"].tobytes())
    return digest.hexdigest()


BENCHMARKS: dict[str, SyntheticBenchmark] = {
    # 64 x 64 x 8 (the -tiny presets' grid, 0.4 m voxels: 25.6 m around the ego), so that every model
    # of the comparison trains on the CPU in minutes; 24 training and 8 validation scenes.
    "synthetic-v1": SyntheticBenchmark(
        name="synthetic-v1",
        grid_size=(64, 64, 8),
        train_scenes=24,
        val_scenes=8,
        val_first_scene=100,
        fingerprint="d5f3458568a8f652a0e1c05d809a70099cef00cf4942bb77dd4c2411855676be",
    ),
}


def get_benchmark(name: str) -> SyntheticBenchmark:
    """The registered benchmark `name` (``synthetic-v1``); an unknown name lists the known ones."""

    if name not in BENCHMARKS:
        raise BenchmarkError(
            f"Unknown benchmark {name!r}.{did_you_mean(name, BENCHMARKS)} Available: {', '.join(BENCHMARKS)}."
        )
    return BENCHMARKS[name]


SPLITS = frozenset({"train", "val", "test", "trainval", "mini_train", "mini_val"})


def dataset_of(root: str | Path) -> dict[str, str]:
    """A dataset folder's own name, version and split, as a model card names them: a named benchmark's
    (``synthetic-v1``, its fingerprint's first 8 hex digits) or the index's (``occ3d-nuscenes`` ...);
    the split is the folder's name where it names one (``val``, ``mini_train`` ...)."""
    root = Path(root)
    split = {"split": root.name} if root.name in SPLITS else {}
    manifest = root.parent / MANIFEST
    if manifest.is_file():
        saved = json.loads(manifest.read_text())
        return {"name": saved["benchmark"]["name"], "version": saved["fingerprint"][:8], **split}
    index = SceneIndex.load(root)
    version = index.provenance.get("convert", {}).get("version")
    return {"name": index.dataset or root.name, **({"version": str(version)} if version else {}), **split}
