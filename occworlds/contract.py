"""The data contract: what occupancy, ego motion and tokens look like everywhere in occworlds.

Axis glossary (used in shape comments across the package)::

    B batch   T time (frames at 2 Hz)   X, Y, Z voxel grid   K classes
    C channels   h, w token grid of one scale   V codebook size   D code dimension   M driving modes

- **Occupancy** is an integer tensor ``(B, T, X, Y, Z)`` of class ids: uint8 as the data gives it,
  int64 as users make it; a tokenizer's ``quantize`` receives it checked and as int64, whoever calls it
  (:class:`occworlds.tokenizers.Tokenizer`, the one place that converts). Occ3D-nuScenes: 200 x 200 x 16
  voxels of 0.4 m over x, y in [-40, 40] m and z in [-1, 5.4] m, 18 classes where 17 is *free*.
  Grid size, class count and the free id are configurable (:class:`OccupancySpec`).
- **Ego motion** per frame is ``rel_poses (B, T, 2)`` in metres: frame t+1's ego position expressed in
  frame t's lidar frame (x right, y forward), exactly OccWorld's ``gt_ego_fut_trajs[0]``. Trajectories
  are cumulative sums of these offsets.
- **Commands** are one-hot ``(B, T, 3)`` in VAD's order ``[turn right, turn left, go straight]``
  (``pose_mode`` / ``gt_ego_fut_cmd``): right if the 3 s endpoint has x >= 2 m, left if x <= -2 m.
- **Tokens** are one ``LongTensor (B, T, h_k, w_k)`` per scale, coarse scale first.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields, replace

import torch

from .errors import InputError

__all__ = [
    "COMMAND_NAMES",
    "FRAME_RATE_HZ",
    "OCC3D_CLASS_NAMES",
    "OCC3D_NUSCENES",
    "OCC3D_PALETTE",
    "OccupancySpec",
    "check_commands",
    "check_ego",
    "check_occupancy",
]

FRAME_RATE_HZ = 2.0

# Occ3D-nuScenes label ids (OccWorld config/label_mapping/nuscenes-occ.yaml); 17 is free space.
OCC3D_CLASS_NAMES: tuple[str, ...] = (
    "others",
    "barrier",
    "bicycle",
    "bus",
    "car",
    "construction_vehicle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "trailer",
    "truck",
    "driveable_surface",
    "other_flat",
    "sidewalk",
    "terrain",
    "manmade",
    "vegetation",
    "free",
)

# RGB colours of the nuScenes-occupancy palette used by OccWorld's and SurroundOcc's renderers.
OCC3D_PALETTE: tuple[tuple[int, int, int], ...] = (
    (0, 0, 0),
    (255, 120, 50),
    (255, 192, 203),
    (255, 255, 0),
    (0, 150, 245),
    (0, 255, 255),
    (200, 180, 0),
    (255, 0, 0),
    (255, 240, 150),
    (135, 60, 0),
    (160, 32, 240),
    (255, 0, 255),
    (139, 137, 137),
    (75, 0, 75),
    (150, 240, 80),
    (230, 230, 250),
    (0, 175, 0),
    (255, 255, 255),
)

COMMAND_NAMES: tuple[str, ...] = ("turn_right", "turn_left", "go_straight")


@dataclass(frozen=True)
class OccupancySpec:
    """A voxel grid: its size, extent and label set, and the layer its road lies in.

    Every checkpoint records the spec of the occupancy it was trained on (``model.occupancy``), so
    that data of another grid, voxel size or label set is refused with what to change.
    """

    grid_size: tuple[int, int, int] = (200, 200, 16)
    num_classes: int = 18
    free_class: int = 17
    voxel_size: float = 0.4
    point_cloud_range: tuple[float, float, float, float, float, float] = (-40.0, -40.0, -1.0, 40.0, 40.0, 5.4)
    class_names: tuple[str, ...] = OCC3D_CLASS_NAMES
    ground_layer: int | None = None  # the road surface's layer (occworlds.data.ground); None: not measured

    def __post_init__(self) -> None:
        if len(self.class_names) != self.num_classes or not 0 <= self.free_class < self.num_classes:
            raise InputError(
                f"An occupancy spec of {self.num_classes} classes needs as many class names (got "
                f"{len(self.class_names)}) and a free class in [0, {self.num_classes - 1}] (got {self.free_class})."
            )

    @classmethod
    def for_grid(
        cls, grid_size: tuple[int, int, int], num_classes: int = 18, free_class: int = 17, voxel_size: float = 0.4
    ) -> OccupancySpec:
        """Occ3D's conventions at another grid size: voxels of 0.4 m (or `voxel_size`), the ego at the
        centre of x and y, z from -1 m; Occ3D's class names for 18 classes. What a model built from a
        preset expects."""
        X, Y, Z = grid_size
        v = voxel_size
        names = (
            OCC3D_CLASS_NAMES
            if num_classes == len(OCC3D_CLASS_NAMES)
            else tuple(f"class_{i}" for i in range(num_classes))
        )
        return cls(
            grid_size=tuple(grid_size),
            num_classes=num_classes,
            free_class=free_class,
            voxel_size=v,
            point_cloud_range=(-X * v / 2, -Y * v / 2, -1.0, X * v / 2, Y * v / 2, -1.0 + Z * v),
            class_names=names,
        )

    @classmethod
    def from_grid(cls, grid: dict) -> OccupancySpec:
        """The spec of a scene index's ``grid`` entry (size, voxel_size, range, num_classes, free_class,
        and class_names and ground_layer where it has them)."""
        base = cls.for_grid(tuple(grid["size"]), grid["num_classes"], grid["free_class"])
        return replace(
            base,
            voxel_size=grid.get("voxel_size", base.voxel_size),
            point_cloud_range=tuple(grid.get("range", base.point_cloud_range)),
            class_names=tuple(grid.get("class_names", base.class_names)),
            ground_layer=grid.get("ground_layer"),
        )

    def to_dict(self) -> dict:
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict) -> OccupancySpec:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})

    def mismatches(self, data: OccupancySpec) -> list[tuple[str, str]]:
        """What `data` has that differs from this spec (the model's): (what, how to adapt it) pairs."""
        out = []
        if data.grid_size != self.grid_size:
            size = " ".join(map(str, self.grid_size))
            out.append(
                (
                    f"grid {data.grid_size} instead of {self.grid_size}",
                    f"crop (or pad) the data to the model's range {_rounded(self.point_cloud_range)} (`occworlds data "
                    f"crop DATA OUT --size {size}`, or --crop on `occworlds eval` and `forecast`), or use a model of "
                    "the data's grid",
                )
            )
        if not math.isclose(data.voxel_size, self.voxel_size, abs_tol=1e-6):
            out.append(
                (
                    f"voxels of {data.voxel_size} m instead of {self.voxel_size} m",
                    "resample the data to the model's voxels",
                )
            )
        elif data.grid_size == self.grid_size and not all(
            math.isclose(a, b, abs_tol=1e-6) for a, b in zip(data.point_cloud_range, self.point_cloud_range)
        ):
            out.append(
                (
                    f"the range {_rounded(data.point_cloud_range)} instead of {_rounded(self.point_cloud_range)}",
                    "the grid sits elsewhere around the ego; shift the data to the model's range",
                )
            )
        if (data.num_classes, data.free_class, data.class_names) != (
            self.num_classes,
            self.free_class,
            self.class_names,
        ):
            out.append(
                (
                    f"{data.num_classes} classes (free {data.free_class}) instead of {self.num_classes} (free "
                    f"{self.free_class}: {', '.join(self.class_names)})",
                    "remap the labels to the model's (`occworlds data convert DATA OUT --labels SCHEME`)",
                )
            )
        return out

    def differences(self, data: OccupancySpec) -> list[str]:
        """What `data` has that differs from this spec (the model's), each with how to adapt it."""
        return [f"{what}: {how}" for what, how in self.mismatches(data)]

    def ground_shift(self, data: OccupancySpec) -> int | None:
        """The layers to move `data` up by so that its road lies on this spec's; None when either is unknown."""
        if None in (data.ground_layer, self.ground_layer):
            return None
        return self.ground_layer - data.ground_layer

    def check_fits(self, data: OccupancySpec, source: str) -> None:
        """Raise a ``ValueError`` naming every difference of `data` (read from `source`) from this spec,
        the model's, with how to adapt it; warn when only the road's layer differs."""
        problems = self.differences(data)
        if problems:
            raise InputError(
                f"{source} does not fit this model: it has " + "; ".join(problems) + ". `occworlds data crop DATA "
                "OUT --like MODEL` fits it all at once (labels, voxels, grid and road layer), as --crop on `occworlds "
                "eval`, `forecast` and `demo` does."
            )
        shift = self.ground_shift(data)
        if shift:
            warnings.warn(
                f"{source} has its road at layer {data.ground_layer}, the model's training data at layer "
                f"{self.ground_layer}: shift the data by {shift} layers along z, "
                "or expect a poor reconstruction.",
                stacklevel=2,
            )


def _rounded(values: tuple[float, ...]) -> tuple[float, ...]:
    """Coordinates as they read: -0.2, not -0.19999999999999996."""
    return tuple(round(v, 4) + 0.0 for v in values)


OCC3D_NUSCENES = OccupancySpec()


def check_occupancy(
    occ: torch.Tensor,
    *,
    num_classes: int,
    grid_size: tuple[int, int, int] | None = None,
    expected: OccupancySpec | None = None,
    name: str = "occ",
) -> None:
    """Raise a ``ValueError`` unless `occ` is an integer ``(B, T, X, Y, Z)`` tensor of ids < num_classes,
    on `grid_size` (or `expected`'s grid, whose voxels and range the error then names)."""
    if not isinstance(occ, torch.Tensor):
        raise InputError(f"{name} must be a torch.Tensor of class ids, got {type(occ).__name__}.")
    if occ.dtype.is_floating_point or occ.dtype.is_complex or occ.dtype == torch.bool:
        raise InputError(
            f"{name} must hold integer class ids (uint8 or int64), got dtype {occ.dtype}. "
            "Pass labels, not logits or one-hot: e.g. logits.argmax(-1)."
        )
    if occ.dim() != 5:
        raise InputError(
            f"{name} must have shape (B, T, X, Y, Z), got {tuple(occ.shape)} ({occ.dim()} dims). "
            "Add the missing axes, e.g. occ[None, None] for one frame."
        )
    grid_size = expected.grid_size if grid_size is None and expected is not None else grid_size
    if grid_size is not None and tuple(occ.shape[2:]) != tuple(grid_size):
        message = f"{name} has grid {tuple(occ.shape[2:])}, but this model expects {tuple(grid_size)}"
        if expected is not None:
            low, high = expected.point_cloud_range[:3], expected.point_cloud_range[3:]
            message += (
                f": voxels of {expected.voxel_size} m over x, y, z from {low} to {high} m. Crop (or pad) the data "
                "to that range at that voxel size (`occworlds data crop`, or --crop on `occworlds eval` and "
                "`forecast`), or use a model trained on the data's grid"
            )
        raise InputError(message + ".")
    if occ.numel():
        low, high = int(occ.min()), int(occ.max())
        if low < 0 or high >= num_classes:
            raise InputError(
                f"{name} holds class ids in [{low}, {high}], outside [0, {num_classes - 1}] "
                f"for {num_classes} classes. Remap the labels, or set num_classes."
            )


def check_commands(commands: torch.Tensor) -> None:
    """Raise a ``ValueError`` unless `commands` is exactly one-hot ``(B, T, 3)``."""
    if commands.dim() != 3 or commands.shape[-1] != len(COMMAND_NAMES):
        raise InputError(
            f"commands must be one-hot with shape (B, T, 3) [turn right, turn left, go straight], "
            f"got {tuple(commands.shape)}."
        )
    if not ((commands == 0) | (commands == 1)).all() or not (commands.sum(-1) == 1).all():
        raise InputError("commands must be exactly one-hot per frame (one 1 and two 0s).")


def check_ego(
    rel_poses: torch.Tensor, commands: torch.Tensor, *, frames: int | None = None, pose_dims: int = 2
) -> None:
    """Raise a ``ValueError`` unless `rel_poses` is finite ``(B, T, pose_dims)`` and `commands` one-hot
    ``(B, T, 3)``; `pose_dims` 2 is (x, y) metres, 3 adds the turn (:mod:`occworlds.ego`)."""
    if rel_poses.dim() != 3 or rel_poses.shape[-1] != pose_dims:
        raise InputError(
            f"rel_poses must have shape (B, T, {pose_dims}), got {tuple(rel_poses.shape)}: (x, y) metres per frame, "
            "then the turn in radians for a model with ego_yaw (occworlds.ego.ego_steps(window, 3) gives them)."
        )
    if not rel_poses.dtype.is_floating_point:
        raise InputError(f"rel_poses must be floating point metres, got dtype {rel_poses.dtype}.")
    if not torch.isfinite(rel_poses).all():
        bad = (~torch.isfinite(rel_poses)).nonzero()[0].tolist()
        raise InputError(
            f"rel_poses holds NaN or inf (first at batch {bad[0]}, frame {bad[1]}). Fix or drop that frame."
        )
    if commands.dim() != 3 or commands.shape[-1] != len(COMMAND_NAMES):
        raise InputError(
            f"commands must be one-hot with shape (B, T, 3) [turn right, turn left, go straight], "
            f"got {tuple(commands.shape)}."
        )
    if commands.shape[:2] != rel_poses.shape[:2]:
        raise InputError(f"rel_poses {tuple(rel_poses.shape)} and commands {tuple(commands.shape)} disagree on (B, T).")
    if not ((commands == 0) | (commands == 1)).all() or not (commands.sum(-1) == 1).all():
        raise InputError("commands must be exactly one-hot per frame (one 1 and two 0s).")
    if frames is not None and rel_poses.shape[1] != frames:
        raise InputError(
            f"rel_poses and commands have T = {rel_poses.shape[1]} frames, expected {frames} (the occupancy's T)."
        )
