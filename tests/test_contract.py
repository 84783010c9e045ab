"""The data contract's validators give errors that name the problem and the fix."""

from __future__ import annotations

import pytest
import torch

from occworlds.contract import OCC3D_CLASS_NAMES, OCC3D_NUSCENES, OCC3D_PALETTE, check_ego, check_occupancy


def test_occ3d_constants():
    assert len(OCC3D_CLASS_NAMES) == len(OCC3D_PALETTE) == OCC3D_NUSCENES.num_classes == 18
    assert OCC3D_CLASS_NAMES[OCC3D_NUSCENES.free_class] == "free"
    assert OCC3D_NUSCENES.grid_size == (200, 200, 16)


def test_check_occupancy_accepts_uint8_and_int64():
    check_occupancy(torch.zeros(1, 2, 4, 4, 2, dtype=torch.uint8), num_classes=18)
    check_occupancy(torch.full((1, 1, 4, 4, 2), 17), num_classes=18, grid_size=(4, 4, 2))


@pytest.mark.parametrize(
    ("occ", "message"),
    [
        (torch.zeros(1, 1, 4, 4, 2), "integer class ids"),
        (torch.zeros(4, 4, 2, dtype=torch.long), r"shape \(B, T, X, Y, Z\), got \(4, 4, 2\)"),
        (torch.full((1, 1, 4, 4, 2), 18), r"class ids in \[18, 18\], outside \[0, 17\]"),
        (torch.full((1, 1, 4, 4, 2), -1), r"outside \[0, 17\]"),
    ],
)
def test_check_occupancy_errors(occ, message):
    with pytest.raises(ValueError, match=message):
        check_occupancy(occ, num_classes=18)


def test_check_occupancy_grid_mismatch():
    with pytest.raises(ValueError, match=r"grid \(4, 4, 2\), but this model expects \(200, 200, 16\)"):
        check_occupancy(torch.zeros(1, 1, 4, 4, 2, dtype=torch.long), num_classes=18, grid_size=(200, 200, 16))


def _ego(T=3):
    commands = torch.zeros(1, T, 3)
    commands[..., 2] = 1
    return torch.zeros(1, T, 2), commands


def test_check_ego_ok_and_errors():
    poses, commands = _ego()
    check_ego(poses, commands, frames=3)
    bad = poses.clone()
    bad[0, 1, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN or inf .*frame 1"):
        check_ego(bad, commands)
    with pytest.raises(ValueError, match="exactly one-hot"):
        check_ego(poses, commands * 2)
    with pytest.raises(ValueError, match=r"shape \(B, T, 2\)"):
        check_ego(poses[..., :1], commands)
    with pytest.raises(ValueError, match="expected 5"):
        check_ego(poses, commands, frames=5)
    with pytest.raises(ValueError, match=r"disagree on \(B, T\)"):
        check_ego(poses, commands[:, :2])
