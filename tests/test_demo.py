"""The main job at reduced size: the bundled model forecasts a synthetic scene, scored and drawn."""

from __future__ import annotations

import json

from PIL import Image

from occworlds.cli import main


def test_demo_prints_the_tables_and_draws_each_scene(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--scenes", "2", "--frames", "12"]) == 0
    out = capsys.readouterr().out
    assert "| cascadeocc-tiny.synthetic |" in out and "L2 at t (m), UniAD" in out
    assert "| copy-last |" in out and "| copy-warped |" in out  # the rows to read the model against
    # every figure with its interval, the paired differences, and the sample called small
    assert out.count("| (95 % interval) |") >= 3 and "Only 2 scenes" in out
    assert "| cascadeocc-tiny.synthetic minus |" in out and "(paired over scenes)" in out
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["statistics"]["scenes"] == ["synth-1000", "synth-1001"] and set(saved["differences"]) == {
        "copy-last",
        "copy-warped",
        "past-motion",  # the strongest copy that knows only the past (the demo plans)
    }
    scene = tmp_path / "synth-1000"
    with Image.open(scene / "panel.png") as panel:
        assert panel.width > 300 and panel.height > 300
    with Image.open(scene / "forecast.gif") as gif:
        assert gif.n_frames > 6  # history, then the forecast
    assert (scene / "voxels.png").is_file() and (scene / "trajectory.json").is_file()
    assert len(list((scene / "gts").rglob("labels.npz"))) == 6
