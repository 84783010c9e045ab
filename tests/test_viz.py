"""Pictures: hand-made scenes whose known voxels must land on known pixels and known metres, colours a
reader can tell apart, the files viz writes, and the curves of runs and evaluations."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from occworlds.cli import main
from occworlds.data import SynthConfig, synthesize, write_frame
from occworlds.errors import InputError
from occworlds.viz import (
    ERROR_COLOURS,
    Column,
    Drawing,
    bev_extent,
    bev_image,
    error_image,
    figure_pixels,
    forecast_figure,
    lidar_to_ego,
    palette,
    render_voxels,
    save_animation,
    save_figure,
    scene_figure,
    section,
)
from occworlds.viz.curves import horizon_figure, training_figure
from occworlds.viz.files import render_path

FREE, CAR, PEDESTRIAN, ROAD, MANMADE, VEGETATION = 17, 4, 7, 11, 15, 16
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


def test_trajectories_and_the_grid_are_placed_in_ego_metres():
    # 4 m along the lidar's y (forward) is 4 m forward of the ego; 2 m along its x (right) is 2 m to the right.
    np.testing.assert_allclose(lidar_to_ego(np.array([[0.0, 4.0], [2.0, 0.0]])), [[4.0, 0.0], [0.0, -2.0]])
    assert bev_extent((40, 20), 0.4) == (4.0, -4.0, -8.0, 8.0)  # left on the left, forward up, the ego at 0


def _tile_pixels(fig, ax, points):
    """Pixel (column, row) of data points of `ax` in `fig` rendered at its own DPI."""
    pixels = figure_pixels(fig, dpi=fig.dpi)
    height = pixels.shape[0]
    xy = ax.transData.transform(points)
    return pixels, [(round(x), round(height - y)) for x, y in xy]


def test_a_tile_draws_the_car_where_it_is_the_ego_box_and_the_planned_path():
    occ = np.full((40, 40, 2), FREE, np.uint8)
    occ[30, 20, 0] = CAR  # voxel x 30 = (30.5 - 20) * 0.4 = 4.2 m ahead, y 20 = 0.2 m left
    planned = np.array([[0.0, 2.0], [0.0, 6.0]])  # straight ahead, lidar frame
    fig = forecast_figure([Column("+1 s", forecast=occ, step=2)], Drawing(trajectories={"planned": planned}), tile=6)
    (ax,) = fig.axes
    pixels, ((cx, cy), (ex, ey), (px, py)) = _tile_pixels(fig, ax, [(0.2, 4.2), (0.925, 0.0), (0.0, 6.0)])
    assert tuple(pixels[cy, cx]) == tuple(COLOURS[CAR])
    assert pixels[ey, ex - 2 : ex + 3].min() < 60  # the ego box's side, 1.85 m wide: a dark line at 0.925 m
    assert tuple(pixels[py, px]) == (0, 0, 0)  # the planned path's last dot


def test_sections_cut_through_the_ego_with_z_up():
    occ = scene()
    X, Y, Z = occ.shape
    side = section(occ, "side", index=3)  # the x-z plane holding the car
    assert side.shape == (Z, X) and side[Z - 1 - 1, 12] == CAR and side[Z - 1, 12] == ROAD
    front = section(occ, "front", index=2)  # the y-z plane holding the building
    assert front.shape == (Z, Y) and front[Z - 1 - 2, Y - 1 - 7] == MANMADE and front[0, Y - 1 - 7] == FREE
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
    picture = np.asarray(render_voxels(occ, cube=16, voxel_size=None))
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


def test_the_isometric_view_outlines_the_ego_standing_on_the_road():
    occ = np.full((20, 20, 4), FREE, np.uint8)
    occ[:, :, 0] = ROAD
    with_ego = np.asarray(render_voxels(occ, cube=8))
    without = np.asarray(render_voxels(occ, cube=8, voxel_size=None))
    changed = np.nonzero((with_ego != without).any(-1))
    assert len(changed[0]) > 50 and (with_ego[changed] < 40).all()  # black lines, near the centre
    cols = changed[1]
    assert abs(cols.mean() - with_ego.shape[1] / 2) < with_ego.shape[1] / 8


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


# ---- colours a reader can tell apart ---------------------------------------------------------
def _linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, float) / 255
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _lab(rgb_linear: np.ndarray) -> np.ndarray:
    """CIELAB (D65) of linear sRGB."""
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = rgb_linear @ m.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


# Machado, Oliveira and Fernandes (2009), severity 1: linear-RGB simulations of dichromat vision.
DICHROMATS = {
    "protan": [[0.152286, 1.052583, -0.204868], [0.114503, 0.786281, 0.099216], [-0.003882, -0.048116, 1.051998]],
    "deutan": [[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413], [-0.011820, 0.042940, 0.968881]],
    "tritan": [[1.255528, -0.076749, -0.178779], [-0.078411, 0.930809, 0.147602], [0.004733, 0.691367, 0.303900]],
}


def test_error_colours_are_apart_from_every_class_and_from_each_other_for_colour_blind_readers():
    errors = np.array(list(ERROR_COLOURS.values()))
    classes = _lab(_linear(COLOURS[:FREE]))
    to_classes = np.linalg.norm(_lab(_linear(errors))[:, None] - classes[None], axis=-1)
    assert to_classes.min() > 29, to_classes.min()  # the old "missed" red was 13 from pedestrian
    for name, matrix in DICHROMATS.items():
        seen = _lab(np.clip(_linear(errors) @ np.array(matrix).T, 0, 1))
        apart = np.linalg.norm(seen[:, None] - seen[None], axis=-1)[np.triu_indices(len(errors), 1)]
        assert apart.min() > 32, (name, apart.min())


def test_every_class_is_visible_on_white():
    from occworlds.contract import OCC3D_PALETTE

    luma = COLOURS.astype(float) @ np.array([0.299, 0.587, 0.114]) / 255
    assert (luma[:17] <= 0.751).all()  # manmade was (230, 230, 250) on white: luma 0.91
    assert tuple(COLOURS[4]) == OCC3D_PALETTE[4]  # dark enough colours keep OccWorld's values


# ---- figures and animations ------------------------------------------------------------------
def test_the_panel_puts_the_truth_above_the_forecast_above_the_errors():
    frames = [scene(t=t) for t in range(6)]
    columns = [Column("now", frames[0]), *[Column(f"+{s / 2:g} s", frames[s], frames[s - 1], s) for s in (2, 4)]]
    fig = forecast_figure(columns, Drawing())
    drawn = [ax for ax in fig.axes if ax.axison]
    assert len(drawn) == 1 + 2 * 3  # "now" has the truth only; each horizon its three rows
    assert [ax.get_ylabel().split("\n")[0] for ax in drawn if ax.get_ylabel()] == ["truth", "forecast", "errors"]
    tops = sorted({round(ax.get_position().y1, 3) for ax in drawn}, reverse=True)
    assert len(tops) == 3
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert {"car", "driveable surface", "manmade", "ego", "missed", "false alarm"} <= set(texts)
    with pytest.raises(InputError, match="at least one frame"):
        forecast_figure([Column("empty")], Drawing())


def test_figures_save_as_png_at_a_dpi_and_as_svg_and_pdf_with_real_text(tmp_path):
    fig = scene_figure(scene(40, 40, 8))
    small = Image.open(save_figure(fig, tmp_path / "a.png", dpi=50)).size
    big = Image.open(save_figure(fig, tmp_path / "b.png", dpi=100)).size
    assert big[0] == pytest.approx(2 * small[0], abs=2)
    svg = save_figure(fig, tmp_path / "a.svg").read_text()
    assert svg.lstrip().startswith("<?xml") and "bird's-eye view" in svg and "driveable surface" in svg
    assert "DejaVu Sans" in svg  # a real font, spaces and all
    assert save_figure(fig, tmp_path / "a.pdf").read_bytes()[:5] == b"%PDF-"
    with pytest.raises(InputError, match=r"\.png, \.svg, \.pdf"):
        save_figure(fig, tmp_path / "a.jpg")


def test_animations_keep_one_size_real_time_as_gif_and_mp4(tmp_path):
    frames = [np.full((40, 60, 3), 40 * t, np.uint8) for t in range(4)]
    with Image.open(save_animation(frames, tmp_path / "a.gif")) as gif:
        assert gif.n_frames == 4 and gif.info["duration"] == 500  # real time at 2 Hz
    with pytest.raises(InputError, match="one size"):
        save_animation([frames[0], frames[0][:20]], tmp_path / "b.gif")
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    odd = [f[:39, :59] for f in frames]  # H.264 needs even sides: padded
    mp4 = save_animation(odd, tmp_path / "a.mp4")
    assert mp4.read_bytes()[4:8] == b"ftyp"
    count, seconds = imageio_ffmpeg.count_frames_and_secs(str(mp4))
    assert count == 4 and seconds == pytest.approx(2.0, abs=0.1)


def _forecast_folder(tmp_path, data):
    """A forecast folder: three frames of the scene standing in for a forecast of it."""
    folder = tmp_path / "forecast"
    record = data.scenes[0]
    entries = []
    for t in (3, 4, 5):
        token = record.frames[t]["token"]
        semantics = np.load(data.frame_path(record, t))["semantics"]
        ones = np.ones_like(semantics)
        write_frame(folder / "gts" / record.name / token / "labels.npz", semantics, ones, ones)
        entries.append({"token": token, "path": f"gts/{record.name}/{token}/labels.npz"})
    path = [[0, 1], [0, 2], [0, 3]]
    meta = {"scene": record.name, "dataset": str(data.root), "forecast": entries, "planned": path, "ground_truth": path}
    meta["observed"] = [f["token"] for f in record.frames[:3]]
    (folder / "trajectory.json").write_text(json.dumps(meta))
    return folder


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("viz") / "data"
    return synthesize(root, 1, config=SynthConfig(grid_size=(32, 32, 4), frames=6), progress=False)


def test_viz_command_draws_a_frame_a_forecast_and_a_scene(tmp_path, small_data):
    occ = scene()
    ones = np.ones_like(occ)
    write_frame(tmp_path / "labels.npz", occ, ones, ones)
    assert main(["viz", str(tmp_path / "labels.npz")]) == 0
    with Image.open(tmp_path / "labels.png") as image:
        assert image.width > 800
    # One --out rule: a folder always (named after the frame's folder), or a figure file for a frame.
    assert main(["viz", str(tmp_path / "labels.npz"), "--out", str(tmp_path / "pictures")]) == 0
    assert (tmp_path / "pictures" / f"{tmp_path.name}.png").is_file()
    assert main(["viz", str(tmp_path / "labels.npz"), "--out", str(tmp_path / "one.pdf")]) == 0
    assert (tmp_path / "one.pdf").read_bytes()[:4] == b"%PDF"
    assert main(["viz", str(tmp_path / "labels.npz"), "--out", str(tmp_path / "one.gif")]) == 2
    written = render_path(small_data.root, tmp_path / "scene")
    assert [p.name for p in written][-1] == "synth-0000-frame0.png"
    with Image.open(written[0]) as gif:
        assert gif.n_frames == 6
    folder = _forecast_folder(tmp_path, small_data)
    assert main(["viz", str(folder), "--format", "svg", "--dpi", "80"]) == 0
    names = {"panel.svg", "voxels.svg", "forecast.gif"}
    assert names <= {p.name for p in folder.iterdir()}
    with Image.open(folder / "forecast.gif") as gif:
        assert gif.n_frames == 6  # the 3 observed frames, read back from the dataset, then the forecast
        sizes = set()
        for n in range(gif.n_frames):
            gif.seek(n)
            sizes.add(gif.size)
        assert len(sizes) == 1
    assert "now (last observed)" in (folder / "panel.svg").read_text()


# ---- curves ----------------------------------------------------------------------------------
def test_plot_overlays_runs_and_draws_an_evaluation_against_the_horizon(tmp_path):
    from occworlds.train.logs import Record, read_log

    for n, run in enumerate(("a", "b")):
        (tmp_path / run).mkdir()
        records = [Record("train", s, s / 4, s, {"loss": 2.0 / (s + n), "lr": 1e-3}) for s in range(1, 9)]
        records.append(Record("val", 8, 2.0, 9.0, {"recon_miou": 40.0 + n}))
        (tmp_path / run / "metrics.jsonl").write_text("".join(r.to_json() + "\n" for r in records))
    fig = training_figure({run: read_log(tmp_path / run) for run in "ab"})
    titles = [ax.get_title() for ax in fig.axes if ax.axison]
    assert titles == ["training loss", "training lr", "validation recon_miou"]
    assert [len(ax.lines) for ax in fig.axes if ax.axison] == [2, 2, 2]
    assert main(["plot", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "curves.png")]) == 0
    assert (tmp_path / "curves.png").is_file()
    assert main(["plot", str(tmp_path / "nothing")]) == 2

    report = {
        "name": "model",
        "forecasting": {"miou": [60, 55, 50, 45, 40, 35], "iou": [80, 75, 70, 65, 60, 55]},
        "planning": None,
        "intervals": {"miou_1s": [50, 60], "miou_2s": [40, 50], "miou_3s": [30, 40]},
        "references": [{"name": "copy-last", "forecasting": {"miou": [50] * 6, "iou": [70] * 6}}],
    }
    fig = horizon_figure(report)
    miou = fig.axes[0]
    curves = [line for line in miou.lines if not line.get_label().startswith("_")]  # not the bars' caps
    assert [line.get_label() for line in curves] == ["model", "copy-last"]
    np.testing.assert_allclose(curves[0].get_xdata(), [0.5, 1, 1.5, 2, 2.5, 3])
    (bars,) = miou.collections  # the model's 95 % intervals at 1, 2, 3 s (the reference has none)
    assert len(bars.get_segments()) == 3
    (tmp_path / "report.json").write_text(json.dumps(report))
    assert main(["plot", str(tmp_path / "report.json")]) == 0
    assert (tmp_path / "report-horizons.png").is_file()
    with pytest.raises(InputError, match="no forecasting scores"):
        horizon_figure({"name": "tok", "forecasting": None})
