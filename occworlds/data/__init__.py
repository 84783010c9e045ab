"""Data: the Occ3D-nuScenes layout, a safe scene index, windows for training, and a synthetic world.

Three ways to get a scene index (JSON + npz, never pickle):

- ``convert_infos``: from an OccWorld / VAD info pickle, read with a restricted unpickler;
- ``build_index``: from a nuScenes dataroot's JSON tables;
- ``synthesize``: a procedural driving world written in the same layout, and named benchmarks of it
  (``get_benchmark("synthetic-v1")``) with fixed splits and a fingerprint of their frames.

``index_frames`` indexes bare frames without poses (for reconstruction and pictures), and
``crop.crop_dataset`` fits a dataset to another grid.
"""

from .benchmarks import BENCHMARKS, BenchmarkError, SyntheticBenchmark, dataset_of, get_benchmark
from .cache import FrameCache
from .dataset import OccupancyWindows, collate_windows
from .frames import index_frames
from .index import SceneIndex, SceneIndexError, SceneRecord, locate_scene
from .infos import RestrictedUnpickler, UnsafePickleError, convert_infos, load_infos
from .nuscenes import build_index
from .occ3d import OccupancyFileError, read_frame, write_frame
from .stats import balanced_class_weights, class_frequencies, data_occupancy
from .synthetic import SynthConfig, synthesize

__all__ = [
    "BENCHMARKS",
    "BenchmarkError",
    "FrameCache",
    "OccupancyFileError",
    "OccupancyWindows",
    "RestrictedUnpickler",
    "SceneIndex",
    "SceneIndexError",
    "SceneRecord",
    "SynthConfig",
    "SyntheticBenchmark",
    "UnsafePickleError",
    "balanced_class_weights",
    "build_index",
    "class_frequencies",
    "collate_windows",
    "convert_infos",
    "data_occupancy",
    "dataset_of",
    "get_benchmark",
    "index_frames",
    "load_infos",
    "locate_scene",
    "read_frame",
    "synthesize",
    "write_frame",
]
