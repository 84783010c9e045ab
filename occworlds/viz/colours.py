"""The colours every picture and the 3D viewer share: the classes, the error kinds, the trajectories."""

from __future__ import annotations

import numpy as np

from ..contract import OCC3D_CLASS_NAMES, OCC3D_PALETTE

__all__ = ["ERROR_COLOURS", "MAX_LUMA", "TRAJECTORY_COLOURS", "palette", "trajectory_colour"]

# The darkest a class colour may be kept at against the white background: luma 0.75 keeps OccWorld's
# hues recognisable while manmade (230, 230, 250), luma 0.91, was nearly invisible on white.
MAX_LUMA = 0.75

# What an error map paints per voxel or bird's-eye column: three colours of Paul Tol's schemes and a
# pale green for the many correct cells, searched to be at least 29 CIELAB units from every class colour
# of `palette()` (the old red "missed" was 13 from pedestrian) and at least 32 from each other under
# simulated protan, deutan and tritan vision (Machado et al. 2009); tests/test_viz.py measures both.
ERROR_COLOURS: dict[str, tuple[int, int, int]] = {
    "correct": (204, 246, 210),  # pale green
    "wrong class": (60, 30, 0),  # dark brown
    "missed": (238, 51, 119),  # magenta: in the truth, not in the forecast
    "false alarm": (51, 187, 238),  # cyan: in the forecast, not in the truth
}
TRAJECTORY_COLOURS: dict[str, tuple[int, int, int]] = {"ground truth": (0, 160, 0), "planned": (0, 0, 0)}


def trajectory_colour(label: str) -> tuple[int, int, int]:
    """The colour of a trajectory: its own for the known labels, blue for any other."""
    return TRAJECTORY_COLOURS.get(label, (0, 0, 255))


def palette() -> np.ndarray:
    """(18, 3) uint8 RGB colours of the Occ3D classes: the nuScenes-occupancy palette (OccWorld's), each
    colour too light to see on the white background (luma above ``MAX_LUMA``) darkened to it. The free
    class keeps its white, which every view paints as background anyway."""
    colours = np.array(OCC3D_PALETTE, np.float64)
    luma = colours @ np.array([0.299, 0.587, 0.114]) / 255
    dim = np.minimum(1.0, MAX_LUMA / np.maximum(luma, 1e-6))
    dim[OCC3D_CLASS_NAMES.index("free")] = 1.0
    return np.round(colours * dim[:, None]).astype(np.uint8)
