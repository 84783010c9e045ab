"""Nothing lost, nothing escapes (docs/safety.md): no command writes over its input or leaves half a
dataset, a Hub revision cannot lead out of the cache, printed advice cannot carry code, sizes are
checked before allocating, and the failures a careless or hostile user causes end in one named line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from fake_hub import FakeHub

import occworlds
from occworlds._io import sweep_stale, temporary_name
from occworlds._utils import printable, shell_command
from occworlds.cli import main
from occworlds.data import SceneIndex, SceneIndexError, SynthConfig, synthesize
from occworlds.hub import CheckpointError, check_revision, requirement


def _one_line_error(capsys, args: list[str]) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    return err


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("safety") / "d"
    synthesize(root, 2, config=SynthConfig(grid_size=(16, 16, 4), frames=4), progress=False)
    return root


def _frames(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# ---- 1. no command writes over its input ------------------------------------------------------------------


def test_a_crop_or_conversion_into_its_own_source_is_refused_and_nothing_changes(dataset, tmp_path, capsys):
    before = _frames(dataset)
    for out in (dataset, dataset / "inside", dataset.parent):
        error = _one_line_error(capsys, ["data", "crop", str(dataset), str(out), "--size", "8", "8", "4"])
        assert "would overwrite what it reads" in error
        error = _one_line_error(capsys, ["data", "convert", str(dataset), str(out), "--labels", "openocc"])
        assert "would overwrite what it reads" in error
    assert _frames(dataset) == before  # every frame and the index as they were


def test_a_folder_with_content_is_replaced_whole_and_only_when_asked(dataset, tmp_path, capsys):
    out = tmp_path / "crop"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    error = _one_line_error(capsys, ["data", "crop", str(dataset), str(out), "--size", "8", "8", "4"])
    assert f"{out} is not empty: pass --overwrite" in error and (out / "mine.txt").is_file()
    assert main(["data", "crop", str(dataset), str(out), "--size", "8", "8", "4", "--overwrite"]) == 0
    assert not (out / "mine.txt").exists() and SceneIndex.load(out).grid_size == (8, 8, 4)  # replaced whole
    assert main(["data", "synth", "--scenes", "1", "--frames", "2", "--grid", "8", "8", "4", "--out", str(out)]) == 2
    assert "is not empty" in capsys.readouterr().err


def test_index_frames_over_a_dataset_keeps_its_poses_unless_asked(dataset, tmp_path, capsys):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    index = json.loads((copy / "index.json").read_text())
    error = _one_line_error(capsys, ["data", "index-frames", str(copy)])
    assert "index.json exists: writing a new index there would replace it (its poses" in error
    assert json.loads((copy / "index.json").read_text()) == index and SceneIndex.load(copy).poses
    assert main(["data", "index-frames", str(copy), "--overwrite"]) == 0 and not SceneIndex.load(copy).poses


KILLED_CROP = """
import sys, time
import occworlds.data.crop as crop
from occworlds.cli import main
write = crop.write_frame
def slow(*args, **kwargs):
    digest = write(*args, **kwargs)
    print("wrote", flush=True)
    time.sleep(30)
    return digest
crop.write_frame = slow
sys.exit(main(["data", "crop", sys.argv[1], sys.argv[2], "--size", "8", "8", "4", "--z-offset", "1", "--overwrite"]))
"""


def test_a_crop_killed_half_way_leaves_the_old_dataset_and_its_leftover_is_swept(dataset, tmp_path):
    out = tmp_path / "crop"
    assert main(["data", "crop", str(dataset), str(out), "--size", "8", "8", "4"]) == 0
    before = _frames(out)
    process = subprocess.Popen(
        [sys.executable, "-c", KILLED_CROP, str(dataset), str(out)], stdout=subprocess.PIPE, text=True
    )
    assert process.stdout.readline().strip() == "wrote"  # one frame of the new crop written, then killed
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert _frames(out) == before  # the old crop whole: the new one was being written beside it
    leftovers = list(tmp_path.glob(".crop.tmp-*"))
    assert len(leftovers) == 1
    assert main(["data", "check", str(out)]) == 0
    assert (
        main(["data", "crop", str(dataset), str(out), "--size", "8", "8", "4", "--z-offset", "1", "--overwrite"]) == 0
    )
    assert not list(tmp_path.glob(".crop.tmp-*"))  # swept by the next write
    assert "layers 1..4" in SceneIndex.load(out).source


def test_data_check_flags_frames_the_index_was_not_written_with_and_a_mixed_index(dataset, tmp_path, capsys):
    import shutil

    mixed = tmp_path / "mixed"
    shutil.copytree(dataset, mixed)
    index = SceneIndex.load(mixed)
    other = synthesize(
        tmp_path / "other", 2, seed=7, config=SynthConfig(grid_size=(16, 16, 4), frames=4), progress=False
    )
    shutil.copy(other.frame_path(other.scenes[0], 1), index.frame_path(index.scenes[0], 1))  # same grid, not its frame
    assert main(["data", "check", str(mixed)]) == 1
    out = capsys.readouterr().out
    assert "is not the frame this index was written with (its sha256 differs)" in out and "1 unreadable" in out
    shutil.copy(other.root / "index.npz", mixed / "index.npz")  # an index.npz of another write
    with pytest.raises(SceneIndexError, match="index.npz is not the one index.json was written with"):
        SceneIndex.load(mixed)


# ---- 2. revisions checked before any download ---------------------------------------------------------


@pytest.mark.parametrize(
    "revision",
    ["../../../../escaped/ref", "main/../../../../../escaped2", "/abs", "a\\b", "-rf", "main\x1b[2J", "x.lock"],
)
def test_a_revision_that_is_not_a_git_ref_is_refused_before_any_request(tmp_path, monkeypatch, revision):
    import huggingface_hub

    with FakeHub() as hub:
        constants = huggingface_hub.constants
        monkeypatch.setattr(constants, "ENDPOINT", hub.url)
        monkeypatch.setattr(
            constants, "HUGGINGFACE_CO_URL_TEMPLATE", hub.url + "/{repo_id}/resolve/{revision}/{filename}"
        )
        monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "cache" / "hub"))
        monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
        hub.files[("org/name", "c" * 40, "model.safetensors")] = b"x"
        hub.branches[("org/name", revision)] = "c" * 40  # a hostile hub answers whatever it is asked
        with pytest.raises(ValueError, match="is not a branch, tag or commit|cannot be a git ref|not a Hub name"):
            occworlds.from_pretrained(f"hf-hub:org/name@{revision}")
        with pytest.raises(ValueError, match="is not a branch, tag or commit|cannot be a git ref"):
            occworlds.from_pretrained("hf-hub:org/name", revision=revision)
        assert hub.requests == []
    written = list(tmp_path.rglob("*"))
    assert all(p.is_relative_to(tmp_path / "cache") for p in written)


def test_good_revisions_pass():
    for revision in ("main", "v1.0", "refs/pr/1", "a" * 40, "release-2026.12"):
        assert check_revision(revision) == revision


# ---- 3. advice that cannot carry code -----------------------------------------------------------------


def test_install_advice_quotes_what_it_prints_and_names_only_real_package_names(tmp_path):
    from occworlds.hub.format import CheckpointInfo, check_plugins

    def advice(distribution: str, version: str) -> str:
        info = CheckpointInfo(
            "tokenizer",
            {"type": "x"},
            None,
            {},
            2,
            "0",
            ({"kind": "tokenizer", "type": "nope", "distribution": distribution, "version": version},),
        )
        with pytest.raises(CheckpointError) as caught:
            check_plugins(info, tmp_path)
        return str(caught.value)

    assert "pip install 'occworlds-fsq>=0.1.0'" in advice("occworlds-fsq", "0.1.0")
    hostile = advice('x" ; touch /tmp/PWN31 ; echo "', ">=1")
    assert "pip install" not in hostile and "not valid package names: install the plugins by hand" in hostile
    assert "pip install" not in advice("x", "1; rm -rf ~")  # a version that is not PEP 440's
    assert requirement("good-name", "1.2") == "good-name>=1.2" and requirement("bad name", "1") is None
    assert (
        shell_command("occworlds", "data", "crop", "my data; rm -rf ~", "OUT")
        == "occworlds data crop 'my data; rm -rf ~' OUT"
    )


def test_the_advice_of_data_check_quotes_the_paths_it_names(tmp_path, capsys):
    folder = tmp_path / "a folder; touch PWN"
    synthesize(folder, 1, config=SynthConfig(grid_size=(16, 16, 4), frames=2), progress=False)
    assert main(["data", "check", str(folder), "--model", "cascadeocc-tiny.synthetic"]) == 0
    out = capsys.readouterr().out
    fix = next(line for line in out.splitlines() if line.startswith("to fit it"))
    command = fix.split(": ", 1)[1]
    import shlex

    assert shlex.split(command)[3] == str(folder)  # pasted, the folder is one argument, the rest no command


# ---- 4. sizes checked before allocating ------------------------------------------------------------------


def test_giant_grids_crops_and_codebooks_fail_at_once_with_the_size_they_would_need(dataset, tmp_path, capsys):
    start = time.monotonic()
    error = _one_line_error(
        capsys, ["data", "crop", str(dataset), str(tmp_path / "c"), "--size", "2000", "2000", "400"]
    )
    assert "would need 64 GB of memory, above the limit of 8 GB" in error and "OCCWORLDS_MAX_MEMORY_GB" in error
    error = _one_line_error(
        capsys, ["data", "synth", "--grid", "100000", "100000", "100", "--out", str(tmp_path / "s")]
    )
    assert "A synthetic grid of 100000 x 100000 x 100 voxels would need" in error
    with pytest.raises(ValueError, match=r"A codebook of 2000000000 x 64 would need"):
        occworlds.build("quantizer", {"type": "ema-vq"}, codebook_size=2_000_000_000, dim=64)
    with pytest.raises(ValueError, match=r"A grid of 20000 x 20000 x 16 voxels would need"):
        occworlds.build("tokenizer", {"type": "vqvae", "grid_size": [20000, 20000, 16]})
    assert time.monotonic() - start < 20  # refused, not attempted
    os.environ["OCCWORLDS_MAX_MEMORY_GB"] = "100"
    try:  # the limit can be raised
        occworlds.build("quantizer", {"type": "vq"}, codebook_size=1000, dim=8)
    finally:
        del os.environ["OCCWORLDS_MAX_MEMORY_GB"]


# ---- 5. the last tracebacks named ------------------------------------------------------------------------


@pytest.mark.parametrize("value", ["0", "inf", "-0.4", "nan"])
def test_a_voxel_size_that_is_not_a_positive_number_is_one_line(dataset, tmp_path, capsys, value):
    error = _one_line_error(
        capsys, ["data", "crop", str(dataset), str(tmp_path / "c"), "--size", "8", "8", "4", "--voxel-size", value]
    )
    assert "voxel_size must be a finite number > 0" in error
    error = _one_line_error(capsys, ["data", "synth", "--voxel-size", value, "--out", str(tmp_path / "s")])
    assert "voxel_size must be a finite number > 0" in error


def test_an_output_under_a_file_or_with_a_name_too_long_is_one_line(dataset, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    error = _one_line_error(
        capsys, ["data", "crop", str(dataset), str(tmp_path / "file" / "out"), "--size", "8", "8", "4"]
    )
    assert "not a folder" in error
    error = _one_line_error(
        capsys, ["data", "crop", str(dataset), str(tmp_path / ("n" * 300)), "--size", "8", "8", "4"]
    )
    assert "too long" in error


def test_a_damaged_list_of_components_in_a_lone_weights_file_is_named(tmp_path):
    from safetensors.torch import save_file

    tokenizer = occworlds.build("tokenizer", {"type": "vqvae", "grid_size": [16, 16, 4], "base_channels": 8})
    folder = tokenizer.save_pretrained(tmp_path / "tok")
    document = json.loads((folder / "config.json").read_text())
    for damage in ([{"type": "vqvae"}], [{"kind": "tokenizer"}], "not a list", [3]):
        document["occworlds"]["components"] = damage
        weights = tmp_path / "lone.safetensors"
        save_file(
            {"x": torch.zeros(1)}, str(weights), metadata={"format": "pt", "occworlds.config": json.dumps(document)}
        )
        with pytest.raises(CheckpointError, match="its list of components is damaged"):
            occworlds.from_pretrained(weights)


def test_names_with_terminal_escapes_print_escaped(tmp_path, capsys):
    folder = tmp_path / "frames"
    synthesize(tmp_path / "src", 1, config=SynthConfig(grid_size=(16, 16, 4), frames=1), progress=False)
    source = SceneIndex.load(tmp_path / "src")
    scene = folder / "scene\x1b[2J\x1b[31mred"
    scene.mkdir(parents=True)
    (scene / "t.npz").write_bytes(source.frame_path(source.scenes[0], 0).read_bytes())
    assert main(["data", "index-frames", str(folder), "--out", str(tmp_path / "d")]) == 0
    assert main(["data", "check", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "scene\\x1b[2J\\x1b[31mred" in out
    assert printable("tab\tline\n\x07bell\x9b") == "tab\tline\n\\x07bell\\x9b"


# ---- 6. leftovers -----------------------------------------------------------------------------------------


def test_a_killed_processs_temporaries_are_swept_and_a_live_ones_kept(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f"occworlds-crop-{dead.stdout.strip()}-abcd1234"
    stale.mkdir()
    (stale / "labels.npz").write_bytes(b"x")
    live = tmp_path / temporary_name("occworlds-crop-")
    live.mkdir()
    assert sweep_stale(tmp_path, "occworlds-crop-") == [stale] and live.is_dir() and not stale.exists()


def test_a_run_killed_before_its_first_checkpoint_leaves_no_steps_to_repeat(tmp_path):
    from occworlds.train import TrainConfig, Trainer

    data = synthesize(tmp_path / "data", 2, config=SynthConfig(grid_size=(32, 32, 8), frames=6), progress=False)
    base = {
        "stage": "tokenizer",
        "model": {"type": "cascadeocc-tiny", "tokenizer": {"grid_size": [32, 32, 8]}},
        "data": {"root": str(data.root), "window": 2, "draws_per_scene": 1},
        "epochs": 1,
        "batch_size": 1,
        "log_every": 1,
        "checkpoint_every": 1000,
        "out": str(tmp_path / "run"),
    }
    config = TrainConfig.from_dict(base)
    (tmp_path / "run").mkdir()
    with open(tmp_path / "run" / "metrics.jsonl", "w") as log:  # what a run killed at step 2 left
        log.write('{"step": 1, "loss": 9.0}\n{"step": 2, "loss": 8.0}\n')
    Trainer(config, device="cpu", progress=False).fit()
    steps = [json.loads(line)["step"] for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(set(steps)) and 9.0 not in [
        json.loads(line).get("loss") for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    ]
