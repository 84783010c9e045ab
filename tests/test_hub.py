"""Saved models: safetensors that carry their config, loaded strictly, with clear errors."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file, save_file

import occworlds
from occworlds.hub import CheckpointError, from_pretrained, load_weights, read_config, save_pretrained
from occworlds.models import WorldModel


@pytest.fixture(scope="module")
def model() -> WorldModel:
    torch.manual_seed(0)
    return occworlds.build_model("cascadeocc-tiny").eval()


def test_a_world_model_roundtrips_with_its_config_and_card(model, tmp_path):
    folder = save_pretrained(model, tmp_path / "m", card={"name": "tiny", "metrics": {"iou": 1.0}})
    assert sorted(p.name for p in folder.iterdir()) == ["README.md", "config.json", "model.safetensors"]
    loaded = occworlds.from_pretrained(folder)
    assert isinstance(loaded, WorldModel) and not loaded.training
    assert loaded.config == model.config
    for name, value in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], value), name
    meta = read_config(folder)
    assert meta["kind"] == "model" and meta["card"]["metrics"] == {"iou": 1.0}
    assert "occworlds.from_pretrained" in (folder / "README.md").read_text()
    # The weights file alone is enough: its metadata repeats the config.
    alone = from_pretrained(folder / "model.safetensors")
    assert alone.config == model.config


def test_a_tokenizer_roundtrips_and_a_save_replaces_the_previous_one(model, tmp_path):
    folder = save_pretrained(model.tokenizer, tmp_path / "tok")
    save_pretrained(model.tokenizer, folder)  # overwrite in place
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tok"]  # no temporary folders left behind
    loaded = from_pretrained(folder)
    assert loaded.config == model.tokenizer.config
    occ = torch.randint(0, 18, (1, 1, *model.tokenizer.grid_size))
    with torch.no_grad():
        assert all(torch.equal(a, b) for a, b in zip(loaded.encode(occ), model.tokenizer.encode(occ)))


def test_corrupt_or_truncated_weights_are_named(model, tmp_path):
    folder = save_pretrained(model, tmp_path / "m")
    weights = folder / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        from_pretrained(folder)
    (folder / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        from_pretrained(folder)


def test_weights_of_another_architecture_list_the_keys_that_do_not_fit(model, tmp_path):
    other = occworlds.build_model("cascadeocc-plain-tiny")  # the plain mixer instead of TimeMixer
    path = tmp_path / "plain.safetensors"
    save_file({k: v.contiguous() for k, v in other.state_dict().items()}, str(path))
    with pytest.raises(CheckpointError, match=r"does not fit this architecture: \d+ missing: forecaster") as error:
        load_weights(model, path)
    assert "unexpected: forecaster" in str(error.value)
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    key = next(k for k, v in state.items() if v.dim() == 2)
    state[key] = torch.zeros(3, 3)
    save_file(state, str(path))
    with pytest.raises(CheckpointError, match=f"1 with another shape: {key}"):
        load_weights(model, path)


def test_newer_formats_and_foreign_files_are_refused_with_the_fix(model, tmp_path):
    folder = save_pretrained(model, tmp_path / "m")
    meta = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**meta, "format_version": 99}))
    with pytest.raises(CheckpointError, match="pip install -U occworlds"):
        from_pretrained(folder)
    (folder / "config.json").write_text(json.dumps({**meta, "format": "mmengine"}))
    with pytest.raises(CheckpointError, match="not an occworlds checkpoint"):
        from_pretrained(folder)
    bare = tmp_path / "bare.safetensors"
    save_file(load_file(str(folder / "model.safetensors")), str(bare))
    with pytest.raises(CheckpointError, match="no occworlds config"):
        from_pretrained(bare)
    with pytest.raises(FileNotFoundError):
        from_pretrained(tmp_path / "nowhere")
    with pytest.raises(TypeError, match="WorldModel or a registered tokenizer"):
        save_pretrained(torch.nn.Linear(2, 2), tmp_path / "linear")
