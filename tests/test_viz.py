"""Pictures: hand-made scenes whose known voxels must land on known pixels, and the files viz writes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from occworlds.cli import main
from occworlds.data import SynthConfig, synthesize, write_frame
from occworlds.viz import (
    ERROR_COLOURS,
    bev_image,
    draw_bev,
    error_image,
    forecast_animation,
    forecast_panel,
    lidar_to_pixels,
    palette,
    render_voxels,
    save_gif,
    section,
)
from occworlds.viz.files import render_path

FREE, CAR, ROAD, MANMADE, VEGETATION = 17, 4, 11, 15, 16
COLOURS = palette()


def scene(X: int = 20, Y: int = 10, Z: int = 4, t: int = 0) -> np.ndarray:
    """Road everywhere, a car on it at (12 + t, 3), a building column at (2, 7) three voxels tall."""
    occ = np.full((X, Y, Z), FREE, np.uint8)
    occ[:, :, 0] = ROAD
    occ[12 + t, 3, 1] = CAR
    occ[2, 7, :3] = MANMADE
    return occ


def test_bev_shows_the_top_voxel_forward_up_and_left_on_the_left():
    occ = scene()
    image = bev_image(occ)
    X, Y = occ.shape[:2]
    assert image.shape == (X, Y, 3)
    assert tuple(image[X - 1 - 12, Y - 1 - 3]) == tuple(COLOURS[CAR])  # the car hides the road below it
    assert tuple(image[X - 1 - 2, Y - 1 - 7]) == tuple(COLOURS[MANMADE])
    assert tuple(image[X - 1 - 5, Y - 1 - 5]) == tuple(COLOURS[ROAD])
    empty = np.full_like(occ, FREE)
    assert (bev_image(empty) == 255).all()  # free columns are the white background


def test_trajectories_land_where_the_lidar_frame_says():
    occ = np.full((40, 40, 2), FREE, np.uint8)
    # 4 m along the lidar's y (forward) is 10 voxels ahead of the ego, straight up in the picture.
    ((col, row),) = lidar_to_pixels(np.array([[0.0, 4.0]]), (40, 40), 0.4, scale=2)
    assert (col, row) == (40.0, 20.0)
    ((col, row),) = lidar_to_pixels(np.array([[2.0, 0.0]]), (40, 40), 0.4, scale=1)  # 2 m to the right
    assert (col, row) == (25.0, 20.0)
    picture = np.asarray(draw_bev(occ, scale=2, trajectories={"planned": np.array([[0.0, 4.0]])}, ego=False))
    assert tuple(picture[20, 40]) == (0, 0, 0)  # the planned dot
    assert tuple(picture[5, 5]) == (255, 255, 255)


def test_ego_box_is_drawn_at_the_centre():
    picture = np.asarray(draw_bev(np.full((40, 40, 2), FREE, np.uint8), scale=4))
    # ST-P3's ego box is 4.084 m long: about 10 voxels = 40 pixels, centred on row 80.
    column = picture[:, 80 - int(1.85 / 0.4 * 4 / 2)]  # along the box's right edge
    dark = np.nonzero((column == 0).all(-1))[0]
    assert dark.min() == pytest.approx(80 - 20, abs=2) and dark.max() == pytest.approx(80 + 20, abs=2)


def test_sections_cut_through_the_ego_with_z_up():
    occ = scene()
    X, Y, Z = occ.shape
    side = np.asarray(section(occ, "side", index=3, scale=1))  # the x-z plane holding the car
    assert side.shape == (Z, X, 3)
    assert tuple(side[Z - 1 - 1, 12]) == tuple(COLOURS[CAR])
    assert tuple(side[Z - 1, 12]) == tuple(COLOURS[ROAD])
    front = np.asarray(section(occ, "front", index=2, scale=1))  # the y-z plane holding the building
    assert front.shape == (Z, Y, 3)
    assert tuple(front[Z - 1 - 2, Y - 1 - 7]) == tuple(COLOURS[MANMADE])
    assert tuple(front[0, Y - 1 - 7]) == (255, 255, 255)  # free above the building
    with pytest.raises(ValueError, match="'side' or 'front'"):
        section(occ, "top")


def _pixel(x: float, y: float, z: float, cube: int, grid: tuple[int, int, int]) -> tuple[int, int]:
    """Where the isometric view puts a point (the projection of voxels.py, written out)."""
    X, Y, Z = grid

    def project(p: tuple[float, float, float]) -> tuple[float, float]:
        return (p[0] - p[1]) * cube, -(p[0] + p[1]) * cube / 2 - p[2] * cube

    corners = [project(c) for c in [(0, 0, 0), (X, 0, 0), (0, Y, 0), (X, Y, Z), (0, 0, Z)]]
    u, v = project((x, y, z))
    return int(u - min(c[0] for c in corners)), int(v - min(c[1] for c in corners))


def test_isometric_view_shades_faces_and_draws_near_over_far():
    grid = (2, 2, 1)
    occ = np.full(grid, FREE, np.uint8)
    occ[0, 0, 0] = CAR  # near the viewer (behind-right of the ego, above)
    occ[1, 1, 0] = MANMADE  # behind it: its front edge is under the car's top face on screen
    picture = np.asarray(render_voxels(occ, cube=16))
    col, row = _pixel(0.5, 0.5, 1, 16, grid)  # the centre of the car's top face
    assert tuple(picture[row, col]) == tuple(COLOURS[CAR])
    col, row = _pixel(1.5, 1.5, 1, 16, grid)  # the building's top face, unshaded
    assert tuple(picture[row, col]) == tuple(COLOURS[MANMADE])
    col, row = _pixel(0.0, 0.5, 0.5, 16, grid)  # the car's rear face (towards -x), shaded
    rear = picture[row, col + 1].astype(int)
    np.testing.assert_allclose(rear, (COLOURS[CAR] * 0.78).astype(int), atol=1)
    col, row = _pixel(0.5, 0.0, 0.5, 16, grid)  # its right face (towards -y), darker still
    right = picture[row, col - 1].astype(int)
    np.testing.assert_allclose(right, (COLOURS[CAR] * 0.62).astype(int), atol=1)
    assert tuple(picture[0, 0]) == (255, 255, 255)


def test_error_map_names_each_kind_of_mistake():
    truth = np.full((4, 4, 2), FREE, np.uint8)
    forecast = truth.copy()
    truth[0, 0, 0] = forecast[0, 0, 0] = ROAD  # correct
    truth[1, 0, 0], forecast[1, 0, 0] = ROAD, VEGETATION  # wrong class
    truth[2, 0, 0] = CAR  # missed
    forecast[3, 0, 0] = CAR  # false alarm
    errors = error_image(truth, forecast)

    def at(i: int, j: int) -> tuple:
        return tuple(errors[3 - i, 3 - j])  # the picture is flipped like a bird's-eye view

    assert at(0, 0) == ERROR_COLOURS["correct"]
    assert at(1, 0) == ERROR_COLOURS["wrong class"]
    assert at(2, 0) == ERROR_COLOURS["missed"]
    assert at(3, 0) == ERROR_COLOURS["false alarm"]
    assert at(0, 3) == (255, 255, 255)


def test_panel_and_gif_hold_every_horizon(tmp_path):
    frames = [scene(t=t) for t in range(6)]  # the car moves: every GIF frame differs
    path = np.cumsum(np.tile([[0.0, 2.0]], (6, 1)), 0)
    kwargs = dict(steps=[2, 4, 6], planned=path, true_path=path, scale=30)  # a column: 10 x 20 voxels of 30 px
    panel = forecast_panel([frames[1], frames[3], frames[5]], frames[:3], **kwargs)
    assert panel.width >= 3 * 10 * 30  # three horizons side by side
    assert panel.height >= 3 * 20 * 30  # truth, forecast and errors rows
    alone = forecast_panel([frames[1]], steps=[2], scale=30)
    assert 20 * 30 <= alone.height < 2 * 20 * 30  # the forecast row only
    gif = save_gif(
        forecast_animation(frames[:2], frames, frames[::-1], planned=path, true_path=path), tmp_path / "a.gif"
    )
    with Image.open(gif) as image:
        assert image.n_frames == 8  # 2 observed + 6 forecast
        assert image.info["duration"] == 500  # real time at 2 Hz


def test_viz_command_draws_a_frame_a_forecast_and_a_scene(tmp_path):
    occ = scene()
    ones = np.ones_like(occ)
    write_frame(tmp_path / "labels.npz", occ, ones, ones)
    assert main(["viz", str(tmp_path / "labels.npz")]) == 0
    with Image.open(tmp_path / "labels.png") as image:
        assert image.width > 200
    # One --out rule: a folder always (named after the frame's folder), or a .png for a labels.npz.
    assert main(["viz", str(tmp_path / "labels.npz"), "--out", str(tmp_path / "pictures")]) == 0
    assert (tmp_path / "pictures" / f"{tmp_path.name}.png").is_file()
    assert main(["viz", str(tmp_path / "labels.npz"), "--out", str(tmp_path / "one.png")]) == 0
    assert (tmp_path / "one.png").is_file()
    assert main(["viz", str(tmp_path / "labels.npz"), "--out", str(tmp_path / "one.gif")]) == 2
    data = synthesize(tmp_path / "data", 1, config=SynthConfig(grid_size=(32, 32, 4), frames=6), progress=False)
    written = render_path(data.root, tmp_path / "scene")
    with Image.open(written[0]) as gif:
        assert gif.n_frames == 6
    # A forecast folder: three frames of the scene standing in for a forecast of it.
    folder = tmp_path / "forecast"
    record = data.scenes[0]
    entries = []
    for t in (3, 4, 5):
        token = record.frames[t]["token"]
        semantics = np.load(data.frame_path(record, t))["semantics"]
        write_frame(
            folder / "gts" / record.name / token / "labels.npz", semantics, semantics * 0 + 1, semantics * 0 + 1
        )
        entries.append({"token": token, "path": f"gts/{record.name}/{token}/labels.npz"})
    path = [[0, 1], [0, 2], [0, 3]]
    meta = {"scene": record.name, "dataset": str(data.root), "forecast": entries, "planned": path, "ground_truth": path}
    meta["observed"] = [f["token"] for f in record.frames[:3]]
    (folder / "trajectory.json").write_text(json.dumps(meta))
    assert sorted(p.name for p in render_path(folder)) == ["forecast.gif", "panel.png", "voxels.png"]
    with Image.open(folder / "forecast.gif") as gif:
        assert gif.n_frames == 6  # the 3 observed frames, read back from the dataset, then the forecast


def test_every_class_is_visible_on_white_and_full_size_sheets_read_at_a_glance():
    from occworlds.contract import OCC3D_PALETTE
    from occworlds.viz.panels import scene_sheet

    luma = COLOURS.astype(float) @ np.array([0.299, 0.587, 0.114]) / 255
    assert (luma[:17] <= 0.751).all()  # manmade was (230, 230, 250) on white: luma 0.91
    assert tuple(COLOURS[4]) == OCC3D_PALETTE[4]  # dark enough colours keep OccWorld's values
    occ = np.full((200, 200, 16), 17, np.uint8)
    occ[:, :, 0] = 11  # road
    occ[90:110, 90:110, 1:5] = 15  # a building of manmade
    assert section(occ, "side", scale=2, z_scale=4).size == (400, 64)
    sheet = scene_sheet(occ)
    assert sheet.width >= 800 and sheet.height >= 400  # was 822 x 325 px at this grid
