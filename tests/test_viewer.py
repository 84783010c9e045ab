"""The 3D viewer: one HTML file with no network reference whose frames round-trip, and, in a headless
Chromium where one is installed, a page that loads without errors and draws the classes where they are."""

from __future__ import annotations

import base64
import io
import json
import re
import zlib

import numpy as np
import pytest
from PIL import Image

from occworlds.cli import main
from occworlds.data import write_frame
from occworlds.errors import InputError
from occworlds.viz import ERROR_COLOURS, ViewerTime, palette, write_viewer
from occworlds.viz.browser import Browser, find_browser

FREE, CAR, ROAD = 17, 4, 11
COLOURS = palette()
SHARED_FRAME = "../shared/data/occupancy_vis_samples/occ3d_frame.npz"


def street(car_at: int) -> np.ndarray:
    """A 40 x 40 x 4 grid of road with a 4 x 3 x 2 car whose rear is `car_at` voxels along x."""
    occ = np.full((40, 40, 4), FREE, np.uint8)
    occ[:, :, 0] = ROAD
    occ[car_at : car_at + 4, 18:21, 1:3] = CAR
    return occ


def page_data(html: str) -> dict:
    return json.loads(re.search(r'<script type="application/json" id="occ-data">(.*?)</script>', html, re.S)[1])


def test_the_page_holds_its_frames_and_reaches_for_no_network(tmp_path):
    now, later = street(28), street(30)
    times = [ViewerTime("now", truth=now), ViewerTime("+0.5 s", truth=later, forecast=now, step=1)]
    path = write_viewer(tmp_path / "v.html", times, title="a </script> <!-- title", trajectories={"planned": [[0, 1]]})
    html = path.read_text()
    assert html.count("</script>") == 3  # the data, three.js and the viewer: nothing ends them early
    urls = set(re.findall(r"https?://[^\s\"'<>)]+", html))
    assert urls <= {"http://www.w3.org/1999/xhtml"}, urls  # an XML namespace name, never fetched
    assert not re.search(r"<(link|img|iframe)\b|\bsrc\s*=", html)
    data = page_data(html)
    assert data["title"] == "a </script> <!-- title" and data["grid"] == [40, 40, 4]
    grids = [np.frombuffer(zlib.decompress(base64.b64decode(g)), np.uint8).reshape(40, 40, 4) for g in data["grids"]]
    assert [t["truth"] for t in data["times"]] == [0, 1] and data["times"][1]["forecast"] == 2
    np.testing.assert_array_equal(grids[1], later)
    np.testing.assert_allclose(data["trajectories"]["planned"]["points"], [[1.0, 0.0]])  # lidar y forward -> ego x
    assert path.stat().st_size < 800_000  # three.js is most of it
    with pytest.raises(InputError, match=".html"):
        write_viewer(tmp_path / "v.htm", times, title="x")
    with pytest.raises(InputError, match="one shape"):
        write_viewer(tmp_path / "w.html", [ViewerTime("a", truth=now), ViewerTime("b", truth=now[:20])], title="x")


def test_the_view_command_writes_a_frame_and_a_real_occ3d_frame(tmp_path):
    occ = street(28)
    ones = np.ones_like(occ)
    write_frame(tmp_path / "tok" / "labels.npz", occ, ones, ones)
    assert main(["view", str(tmp_path / "tok" / "labels.npz")]) == 0
    data = page_data((tmp_path / "tok" / "labels.html").read_text())
    assert len(data["times"]) == 1 and data["title"] == "tok: a frame"
    try:
        real = np.load(SHARED_FRAME)["semantics"]
    except FileNotFoundError:
        pytest.skip(f"{SHARED_FRAME} is not here (the shared samples are licensed separately)")
    assert main(["view", SHARED_FRAME, "--out", str(tmp_path / "occ3d.html")]) == 0
    data = page_data((tmp_path / "occ3d.html").read_text())
    grid = np.frombuffer(zlib.decompress(base64.b64decode(data["grids"][0])), np.uint8).reshape(200, 200, 16)
    np.testing.assert_array_equal(grid, real)


# ---- in a browser ----------------------------------------------------------------------------
needs_browser = pytest.mark.skipif(
    find_browser() is None,
    reason="no Chromium-family browser installed (Debian: apt-get install chromium; .ci/run installs it)",
)


def _near(picture: np.ndarray, colour, tolerance: int = 4) -> np.ndarray:
    return (np.abs(picture.astype(int) - np.array(colour)) <= tolerance).all(-1)


def _shot(page: Browser) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))


def _screen(page: Browser, x: float, y: float, z: float) -> tuple[int, int]:
    """The page pixel of a point in the viewer's metres (x forward, y left, z up)."""
    return tuple(
        round(v)
        for v in page.evaluate(
            f"(() => {{ const p = new THREE.Vector3({x}, {y}, {z}).project(occworldsViewer.camera);"
            " return [(p.x + 1) / 2 * innerWidth, (1 - p.y) / 2 * innerHeight]; })()"
        )
    )


@needs_browser
@pytest.mark.slow
def test_the_viewer_draws_each_class_where_it_is_and_follows_the_slider_modes_and_toggles(tmp_path):
    now, later = street(28), street(32)  # the car moves 1.6 m forward
    times = [ViewerTime("now", truth=now), ViewerTime("+0.5 s", truth=later, forecast=now, step=1)]
    path = write_viewer(tmp_path / "v.html", times, title="street", voxel_size=0.4)
    with Browser((1280, 800)) as page:
        page.open(path)
        assert page.console_errors == []
        assert {url.split(":")[0] for url in page.requests} <= {"file", "data", "blob"}
        first = _shot(page)

        # Voxel (i, j, k)'s centre is at ((i + 0.5) * 0.4 - 8, (j + 0.5) * 0.4 - 8, (k + 0.5) * 0.4) m.
        car_top = _screen(page, (30 + 0.5) * 0.4 - 8, (19 + 0.5) * 0.4 - 8, 3 * 0.4)  # the car's roof, lit from above
        road = _screen(page, (8 + 0.5) * 0.4 - 8, (30 + 0.5) * 0.4 - 8, 0.4)  # open road behind on the left
        for (col, row), cls in ((car_top, CAR), (road, ROAD)):
            patch = first[row - 2 : row + 3, col - 2 : col + 3]
            assert _near(patch, COLOURS[cls]).all(), (cls, patch[2, 2], COLOURS[cls])

        page.evaluate(
            "(() => { const s = document.getElementById('time'); s.value = '1';"
            " s.dispatchEvent(new Event('input')); })()"
        )
        assert page.evaluate("document.getElementById('time-label').textContent") == "+0.5 s"
        moved = _shot(page)
        assert (moved != first).any(-1).sum() > 500  # the car moved
        col, row = _screen(page, (34 + 0.5) * 0.4 - 8, (19 + 0.5) * 0.4 - 8, 3 * 0.4)
        assert _near(moved[row - 2 : row + 3, col - 2 : col + 3], COLOURS[CAR]).all()

        page.evaluate("document.querySelector('input[value=errors]').click()")
        errors = _shot(page)
        for kind in ("correct", "missed", "false alarm"):  # the forecast kept the car where it was
            assert _near(errors, ERROR_COLOURS[kind]).sum() > 20, kind

        page.evaluate("document.querySelector('input[value=truth]').click()")
        page.evaluate(f"document.querySelector('input[data-class-id=\"{CAR}\"]').click()")
        hidden = _shot(page)[:, 300:]  # right of the panel, whose legend keeps the car's swatch
        assert _near(hidden, COLOURS[CAR]).sum() < 5 and _near(hidden, COLOURS[ROAD]).sum() > 1000
        assert page.console_errors == []
