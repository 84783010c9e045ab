"""The command line: version, listing, and one-line errors for every failure a user can cause."""

from __future__ import annotations

import errno
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

import occworlds
from occworlds.cli import main
from occworlds.data import OccupancyFileError, read_frame


def test_version(capsys):
    try:
        main(["--version"])
    except SystemExit as exit_:
        assert exit_.code == 0
    assert capsys.readouterr().out.strip() == f"occworlds {occworlds.__version__}"


def test_list_shows_every_kind_with_descriptions(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for heading in ("quantizers", "tokenizers", "mixers", "forecasters", "models"):
        assert f"{heading} (" in out
    assert re.search(rf"vqvae2 +occworlds {re.escape(occworlds.__version__)} +Multi-scale VQ-VAE-2", out)
    assert re.search(r"wavenet:gated-conv +occworlds-wavenet \S+ +The context", out)  # each part's provider
    assert "cascadeocc-tiny" in out


def test_list_filters(capsys):
    main(["list", "cascade*"])
    out = capsys.readouterr().out
    assert "cascadeocc-plain" in out and "occworld-tiny" not in out


def test_console_script_is_installed():
    script = Path(sys.executable).parent / "occworlds"
    result = subprocess.run([str(script), "list", "vqvae*"], capture_output=True, text=True)
    assert result.returncode == 0 and "vqvae2" in result.stdout


# ---- failures a user can cause: exit code 2 and one line naming the file, the problem and the fix ----
def _error_of(capsys, args: list[str]) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("error: ")
    return err.strip()


def test_an_unsafe_info_pickle_is_refused_in_one_line(tmp_path, capsys):
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(b"cbuiltins\neval\n(S'1'\ntR.")
    err = _error_of(capsys, ["data", "convert-infos", str(evil), str(tmp_path / "out")])
    assert err.startswith(f"error: {evil}: refused to load builtins.eval: an info file may hold only builtin data")
    assert err.endswith("Nothing was executed. If you trust the file, convert it to plain data in a sandbox.")
    assert not (tmp_path / "out").exists()


def test_damaged_checkpoint_metadata_is_named(tmp_path, capsys):
    model = occworlds.build("tokenizer", {"type": "vqvae", "grid_size": [32, 32, 4], "base_channels": 32})
    folder = occworlds.save_pretrained(model, tmp_path / "tok")
    meta = json.loads((folder / "config.json").read_text())
    (folder / "model.safetensors").unlink()  # config.json alone: no header to disagree with
    (folder / "config.json").write_text(json.dumps({**meta, "occworlds": {"format_version": 2}}))
    err = _error_of(capsys, ["eval", "--checkpoint", str(folder), "--task", "recon", "--data", str(tmp_path)])
    assert err == (
        f"error: {folder / 'config.json'}: its occworlds metadata lacks a kind or a config with a 'type'; the file "
        "is damaged or was edited by hand: save it again with save_pretrained."
    )
    lone = tmp_path / "lone.safetensors"
    save_file({"x": torch.zeros(1)}, str(lone), metadata={"occworlds.config": "{broken"})
    err = _error_of(capsys, ["eval", "--checkpoint", str(lone), "--task", "recon", "--data", str(tmp_path)])
    assert err.startswith(f"error: {lone}: the occworlds config in its metadata is not valid JSON (")
    assert err.endswith("the file is damaged, save or download it again.")


def test_a_malformed_index_and_a_looping_link_are_named(tmp_path, capsys):
    (tmp_path / "index.json").write_text("[]")
    err = _error_of(capsys, ["data", "check", str(tmp_path)])
    assert err == f"error: {tmp_path / 'index.json'} is not an occworlds scene index (format 'list')."
    loop = tmp_path / "loop.npz"
    loop.symlink_to(loop)
    with pytest.raises(OccupancyFileError) as caught:
        read_frame(loop)
    assert str(caught.value) == f"{loop}: a symbolic link that leads to no file (broken, or a loop of links); fix it."


def test_debug_shows_the_traceback(tmp_path, capsys, monkeypatch):
    (tmp_path / "index.json").write_text("[]")
    with pytest.raises(ValueError, match="not an occworlds scene index"):
        main(["--debug", "data", "check", str(tmp_path)])
    monkeypatch.setenv("OCCWORLDS_DEBUG", "1")
    with pytest.raises(ValueError, match="not an occworlds scene index"):
        main(["data", "check", str(tmp_path)])


def test_data_check_warns_about_scenes_too_short_to_evaluate(tmp_path, capsys):
    from occworlds.data import SynthConfig, synthesize

    synthesize(tmp_path, 1, config=SynthConfig(grid_size=(16, 16, 4), frames=8), progress=False)
    assert main(["data", "check", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "1 scenes, 8 frames, 0 unreadable" in out
    assert "warning: 1 scene(s) have fewer than 12 frames, too short for a forecasting window of 11 frames" in out


@pytest.mark.parametrize(
    ("code", "advice"),
    [
        (errno.ENOSPC, "No space left on device; the disk is full: free some space or write somewhere else."),
        (errno.EROFS, "Read-only file system; the file system is read-only: write somewhere else."),
        (errno.EACCES, "Permission denied; fix its permissions or use another place."),
    ],
)
def test_a_write_the_system_refuses_is_one_line_with_the_fix(tmp_path, capsys, monkeypatch, code, advice):
    from occworlds.data import SynthConfig, synthesize
    from occworlds.metrics import EvaluationReport

    synthesize(tmp_path / "data", 1, config=SynthConfig(grid_size=(16, 16, 4), frames=12), progress=False)
    target = tmp_path / "report.json"

    def refused(self, path):
        raise OSError(code, os.strerror(code), str(path))

    monkeypatch.setattr(EvaluationReport, "save", refused)
    args = ["eval", "--baseline", "copy-last", "--data", str(tmp_path / "data"), "--json", str(target)]
    assert main(args) == 2
    written = "" if code == errno.EACCES else "cannot write "  # a permission may be a read's as well
    assert capsys.readouterr().err.splitlines()[-1] == f"error: {written}{target}: {advice}"  # after the bar


def test_every_option_of_every_command_has_a_help_text():
    import argparse

    from occworlds.cli import build_parser

    def walk(parser: argparse.ArgumentParser, path: str) -> list[str]:
        missing = []
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    missing += walk(sub, f"{path} {name}")
            elif not isinstance(action, argparse._HelpAction) and not action.help:
                missing.append(f"{path} {'/'.join(action.option_strings) or action.dest}")
        return missing

    assert walk(build_parser(), "occworlds") == []


def test_data_check_groups_missing_frames_and_rounds_the_range(tmp_path, capsys):
    from occworlds.data import SceneIndex, SynthConfig, synthesize
    from occworlds.data.crop import crop_dataset

    index = synthesize(tmp_path / "d", 1, config=SynthConfig(grid_size=(16, 16, 4), frames=8), progress=False)
    raised = crop_dataset(index, tmp_path / "r", (16, 16, 4), z_offset=2, max_dropped=1, progress=False)  # z from -0.2
    for t in range(8):
        raised.frame_path(raised.scenes[0], t).unlink()
    assert main(["data", "check", str(raised.root)]) == 1
    out = capsys.readouterr().out
    assert "8 of 8 frames are missing, e.g." in out and out.count("labels.npz") == 3  # three named, the rest counted
    assert f"ln -s /path/to/gts {raised.root / 'gts'}" in out
    assert "z -0.2..1.4 m" in out and "0.19999" not in out
    assert SceneIndex.load(raised.root).grid["range"][2] == -0.2


def test_eval_scores_inside_either_mask(tmp_path, capsys):
    from occworlds.data import SynthConfig, synthesize

    synthesize(tmp_path / "d", 1, config=SynthConfig(grid_size=(64, 64, 8), frames=2), progress=False)
    scores = {}
    for mask in ("none", "camera", "lidar"):
        args = ["eval", "--checkpoint", "cascadeocc-tiny.synthetic", "--task", "recon", "--data", str(tmp_path / "d")]
        assert main([*args, "--mask", mask, "--json", str(tmp_path / f"{mask}.json")]) == 0
        scores[mask] = json.loads((tmp_path / f"{mask}.json").read_text())["reconstruction"]["iou"][0]
    assert len(set(scores.values())) == 3  # three different sets of voxels scored


def test_python_dash_m_occworlds_runs_the_command_line():
    import subprocess
    import sys

    from occworlds import __version__

    run = subprocess.run([sys.executable, "-m", "occworlds", "--version"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and __version__ in run.stdout


def test_every_command_describes_itself_with_examples_of_its_own_use():
    import argparse

    from occworlds.cli import build_parser

    def walk(parser: argparse.ArgumentParser, path: str) -> list[str]:
        wrong = []
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    command = f"{path} {name}"
                    examples = (sub.epilog or "").partition("examples:\n")[2].splitlines()
                    if not sub.description or not examples or not all(command in e for e in examples):
                        wrong.append(command)
                    wrong += walk(sub, command)
        return wrong

    assert walk(build_parser(), "occworlds") == []


@pytest.mark.parametrize("command", [["--help"], ["train", "--help"], ["zoo", "info", "--help"]])
def test_help_starts_without_torch(command):
    script = (
        "import sys\nfrom occworlds.cli import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit as exit:\n"
        "    assert exit.code == 0, exit.code\nassert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    done = subprocess.run([sys.executable, "-c", script, *command], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: occworlds")


def test_python_m_occworlds_is_the_command():
    done = subprocess.run([sys.executable, "-m", "occworlds", "zoo", "list"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "cascadeocc-tiny.synthetic" in done.stdout


def test_the_training_package_imports_where_fcntl_is_missing():
    script = "import sys\nsys.modules['fcntl'] = None\nimport occworlds.train\nprint(occworlds.train.RunFolder)"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_recipes_are_listed_copied_and_named_by_config(tmp_path, capsys):
    from occworlds.train import load_recipe

    assert main(["recipes", "list"]) == 0
    listed = capsys.readouterr().out
    assert "synthetic-v1/tokenizer" in listed and "cascadeocc/world-model" in listed
    assert main(["recipes", "copy", "synthetic-v1", str(tmp_path)]) == 0
    copied = tmp_path / "synthetic-v1" / "tokenizer.yaml"
    assert copied.read_text() == (Path(__file__).parents[1] / "recipes/synthetic-v1/tokenizer.yaml").read_text()
    assert main(["recipes", "copy", "synthetic-v1", str(tmp_path)]) == 2  # never over what is there
    assert "exists" in capsys.readouterr().err
    assert load_recipe("synthetic-v1/world-model").stage == "world-model"
    with pytest.raises(FileNotFoundError, match="Did you mean 'synthetic-v1/tokenizer'"):
        load_recipe("synthetic-v1/tokeniser")


def test_zoo_info_is_a_table_and_its_json_on_request(capsys):
    assert main(["zoo", "info", "cascadeocc-tiny.synthetic"]) == 0
    table = capsys.readouterr().out
    rows = {line.split("  ")[0]: line.split("  ")[-1].strip() for line in table.splitlines() if "  " in line}
    assert rows["architecture"] == "cascadeocc-tiny" and len(table.splitlines()) < 40
    assert re.fullmatch(r"[\d.]+ / [\d.]+ / [\d.]+ / [\d.]+", rows["metric forecast_miou_1s_2s_3s_avg"])
    assert main(["zoo", "info", "cascadeocc-tiny.synthetic", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["name"] == "cascadeocc-tiny.synthetic"


def test_an_eval_row_is_named_by_its_model(tmp_path, capsys):
    from occworlds.data import SynthConfig, synthesize

    synthesize(tmp_path, 2, config=SynthConfig(grid_size=(64, 64, 8), frames=12), progress=False)
    assert main(["eval", "--checkpoint", "cascadeocc-tiny.synthetic", "--data", str(tmp_path), "--limit", "1"]) == 0
    assert "| cascadeocc-tiny |" in capsys.readouterr().out
