"""Saved models on huggingface_hub's conventions: own files only, cards that parse, the config as config.json,
the kind from the registry, names without guessing, frozen configs, the occupancy a checkpoint expects."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
import yaml
from huggingface_hub import ModelCard, ModelHubMixin
from safetensors.torch import load_file, save_file

import occworlds
from occworlds import from_pretrained, save_pretrained
from occworlds.contract import OccupancySpec
from occworlds.hub import CheckpointError, load_weights, read_checkpoint
from occworlds.mixers import TemporalMixer
from occworlds.models import WorldModel
from occworlds.tokenizers import Tokenizer

CARD = {
    "name": "tiny",
    "description": "A test model.",
    "license": "OccWorld's terms (not stated: ask its authors)",  # a colon broke the old front matter
    "datasets": ["synthetic-v1"],
    "training": {"steps": 3, "recipe": {"lr": 0.001}},
    "results": [
        {
            "task": "occupancy-forecasting",
            "dataset": {"name": "synthetic-v1", "split": "val", "version": "d5f34585"},
            "protocol": "Windows: 4 from 2 scenes.",
            "measured_at": {"step": 3, "epoch": 1.0},
            "metrics": {"miou_1s": {"value": 12.5, "interval": [10.25, 14.0]}, "iou_mean": {"value": 2.0}},
            "references": {"copy-last": {"miou_1s": {"value": 9.5}}},
        },
        {
            "task": "occupancy-reconstruction",
            "dataset": {"name": "synthetic-v1", "split": "val"},
            "metrics": {"miou": {"value": 80.0, "interval": [78.0, 82.0]}},
        },
    ],
    "limitations": ["Trained on three frames."],
}


@pytest.fixture(scope="module")
def model() -> WorldModel:
    torch.manual_seed(0)
    return occworlds.build_model("cascadeocc-tiny").eval()


def parses_as_a_hub_card(readme) -> ModelCard:
    """A card the Hub renders: YAML front matter that both yaml and huggingface_hub read."""
    text = readme.read_text()
    assert text.startswith("---\n")
    assert isinstance(yaml.safe_load(text.split("---\n")[1]), dict)
    return ModelCard.load(readme)


def test_a_world_model_roundtrips_with_its_config_card_and_occupancy(model, tmp_path):
    folder = save_pretrained(model, tmp_path / "m", card=CARD)
    assert sorted(p.name for p in folder.iterdir()) == ["README.md", "card.json", "config.json", "model.safetensors"]
    loaded = occworlds.from_pretrained(folder)
    assert isinstance(loaded, WorldModel) and not loaded.training
    assert loaded.config == model.config and loaded.occupancy == model.occupancy
    assert all(torch.equal(loaded.state_dict()[k], v) for k, v in model.state_dict().items())
    info = read_checkpoint(folder)
    assert info.kind == "model" and info.card == CARD and info.format_version == 3
    # config.json is the config, flat: the Hub and a reader see the architecture at the top.
    config = json.loads((folder / "config.json").read_text())
    assert config["type"] == "world-model" and config["preset"] == "cascadeocc-tiny"
    assert config["forecaster"]["type"] == "cascade" and config["occupancy"]["grid_size"] == [64, 64, 8]
    # The weights file alone is enough: its header repeats config.json.
    assert from_pretrained(folder / "model.safetensors").config == model.config


def test_saving_into_a_folder_writes_only_its_own_files_and_keeps_the_readme(model, tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "step-10.safetensors").write_bytes(b"precious")
    (run / "notes.txt").write_text("mine")
    (run / "README.md").write_text("# my own card\n")
    model.save_pretrained(run, card=CARD)
    model.save_pretrained(run)  # again, in place
    assert (run / "checkpoints" / "step-10.safetensors").read_bytes() == b"precious"
    assert (run / "notes.txt").read_text() == "mine" and (run / "README.md").read_text() == "# my own card\n"
    assert not [p for p in run.iterdir() if p.name.startswith(".")]  # no temporary files left behind
    model.save_pretrained(run, card=CARD, overwrite_card=True)
    assert "# tiny" in (run / "README.md").read_text()


def test_the_card_is_a_valid_hub_card_with_metrics_and_the_real_name(model, tmp_path):
    folder = model.save_pretrained(tmp_path / "m", card=CARD)
    card = parses_as_a_hub_card(folder / "README.md")
    assert card.data.library_name == "occworlds" and card.data.datasets == ["synthetic-v1"]
    assert card.data.license == "other" and card.data.license_name  # free text is not an SPDX id
    results = {(r.task_type, r.metric_type): r for r in card.data.eval_results}
    assert set(results) == {  # each metric under its own task, the reference rows' figures not among the model's
        ("occupancy-forecasting", "miou_1s"),
        ("occupancy-forecasting", "iou_mean"),
        ("occupancy-reconstruction", "miou"),
    }
    forecast = results["occupancy-forecasting", "miou_1s"]
    assert forecast.metric_value == 12.5 and forecast.metric_name == "mIoU 1s (%)"
    assert (forecast.dataset_name, forecast.dataset_split, forecast.dataset_revision) == (
        "synthetic-v1",
        "val",
        "d5f34585",
    )
    # a table a person reads: one row per figure, its interval, the reference row beside it
    assert "| mIoU 1s (%) | 12.50 | 10.25–14.00 | 9.50 |" in card.text
    assert "Measured at training step 3 (epoch 1.0)." in card.text
    assert "## Limitations" in card.text and "- Trained on three frames." in card.text
    assert "@inproceedings{zheng2024occworld" in card.text and "CascadeOcc: Rethinking" in card.text
    assert f'occworlds.from_pretrained("{folder}")' in card.text and "PATH_OR_REPO_ID" not in card.text
    assert "64 x 64 x 8 voxels of 0.4 m" in card.text


@pytest.mark.parametrize("kind", ["tokenizer", "mixer", "forecaster"])
def test_every_kind_is_saved_as_its_registry_entry_says_and_loads_back(model, kind, tmp_path):
    module = {
        "tokenizer": model.tokenizer,
        "mixer": occworlds.build("mixer", "plain", dim=8, context_dim=8, num_heads=2),  # once saved as a tokenizer
        "forecaster": model.forecaster,
    }[kind]
    folder = module.save_pretrained(tmp_path / kind)
    assert read_checkpoint(folder).kind == kind
    loaded = from_pretrained(folder)
    assert type(loaded) is type(module) and loaded.config == module.config
    assert all(torch.equal(loaded.state_dict()[k], v) for k, v in module.state_dict().items())
    assert type(type(module).from_pretrained(folder)) is type(module)


def test_a_class_loads_only_its_own_kind(model, tmp_path):
    folder = model.tokenizer.save_pretrained(tmp_path / "tok")
    assert isinstance(Tokenizer.from_pretrained(folder), Tokenizer)
    with pytest.raises(CheckpointError, match="holds a tokenizer .* not a WorldModel"):
        WorldModel.from_pretrained(folder)
    with pytest.raises(CheckpointError, match="not a TemporalMixer"):
        TemporalMixer.from_pretrained(folder)
    with pytest.raises(TypeError, match="WorldModel or a registered component"):
        save_pretrained(torch.nn.Linear(2, 2), tmp_path / "linear")


def test_huggingface_hubs_own_from_pretrained_path_loads_our_class(model, tmp_path):
    folder = model.save_pretrained(tmp_path / "m")
    hf_from_pretrained = super(occworlds.hub.HubMixin, WorldModel).from_pretrained
    assert hf_from_pretrained.__func__ is ModelHubMixin.from_pretrained.__func__
    loaded = hf_from_pretrained(str(folder))
    assert isinstance(loaded, WorldModel) and loaded.config == model.config
    tweaked = hf_from_pretrained(str(folder), pose_loss_weight=0.5)  # a real override still applies
    assert tweaked.cfg.pose_loss_weight == 0.5
    tokenizer = super(occworlds.hub.HubMixin, Tokenizer).from_pretrained(
        str(model.tokenizer.save_pretrained(tmp_path / "t"))
    )
    assert tokenizer.config == model.tokenizer.config


def test_config_json_and_the_weights_header_must_agree(model, tmp_path):
    folder = model.save_pretrained(tmp_path / "m")
    config = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**config, "pose_loss_weight": 9.0}))
    with pytest.raises(CheckpointError, match="describe different models: the folder holds parts of two saves"):
        from_pretrained(folder)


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
    config = json.loads((folder / "config.json").read_text())
    newer = {**config, "occworlds": {**config["occworlds"], "format_version": 99}}
    header = load_file(str(folder / "model.safetensors"))
    save_file(header, str(folder / "model.safetensors"), metadata={"occworlds.config": json.dumps(newer)})
    (folder / "config.json").write_text(json.dumps(newer))
    with pytest.raises(CheckpointError, match="pip install -U occworlds"):
        from_pretrained(folder)
    (folder / "model.safetensors").unlink()
    (folder / "config.json").write_text(json.dumps({"architectures": ["BertModel"]}))
    with pytest.raises(CheckpointError, match="not an occworlds checkpoint"):
        read_checkpoint(folder)
    bare = tmp_path / "bare.safetensors"
    save_file(header, str(bare))
    with pytest.raises(CheckpointError, match="no occworlds config"):
        from_pretrained(bare)


def test_the_first_format_still_loads(model, tmp_path):
    """Folders saved before format 2: config.json wrapped the config and the card, the type named the preset,
    and (before format 3) the tokenizer's quantizer was one class's options, without a type."""
    options = {"beta": 1.0, "dead_code_threshold": 0.02, "decay": 0.99, "ema": True, "eps": 1e-05}
    options |= {"kmeans_init": True, "kmeans_iters": 10, "legacy": True, "usage_decay": 0.99}
    tokenizer = {**model.config["tokenizer"], "quantizer": options}
    legacy = {
        "format": "occworlds",
        "format_version": 1,
        "kind": "model",
        "library_version": "0.1.0",
        "config": {**model.config, "type": "cascadeocc-tiny", "tokenizer": tokenizer},
        "card": {"training": {"steps": 5}},
    }
    folder = tmp_path / "old"
    folder.mkdir()
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(folder / "model.safetensors"), metadata={"occworlds.config": json.dumps(legacy)})
    (folder / "config.json").write_text(json.dumps(legacy))
    info = read_checkpoint(folder)
    assert info.format_version == 1 and info.card == {"training": {"steps": 5}} and info.occupancy is None
    loaded = from_pretrained(folder)
    assert loaded.config == model.config  # the same architecture, now typed as what it is (ema-vq)


def test_a_saved_model_names_the_plugins_it_needs(tmp_path, fresh_registry):
    model = occworlds.build_model("occworld-tiny", forecaster={"mixer": {"type": "wavenet:gated-conv"}})
    folder = model.save_pretrained(tmp_path / "with-plugin")
    info = read_checkpoint(folder)
    parts = {(p["kind"], p["type"]): p["distribution"] for p in info.components}
    assert parts[("mixer", "wavenet:gated-conv")] == "occworlds-wavenet"
    assert parts[("tokenizer", "vqvae")] == parts[("quantizer", "ema-vq")] == "occworlds"
    assert [p["distribution"] for p in info.plugins] == ["occworlds-wavenet"]
    assert 'pip install "occworlds-wavenet>=0.1.0"' in (folder / "README.md").read_text()
    del fresh_registry._entries["mixer"]["wavenet:gated-conv"]  # as where the plugin is not installed
    with pytest.raises(CheckpointError, match=r"mixer 'wavenet:gated-conv' \(occworlds-wavenet\)\. Install them: pip"):
        from_pretrained(folder)


def test_names_are_never_guessed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"No such file or folder: runs/final\. .* hf-hub:runs/final"):
        from_pretrained("runs/final")  # a mistyped run folder is not sent to the Hub
    with pytest.raises(FileNotFoundError, match="Did you mean 'cascadeocc-tiny.synthetic'"):
        from_pretrained("cascadeocc-tiny.synthetik")
    with pytest.raises(ValueError, match="hf-hub:org/name or hf-hub:org/name@revision"):
        from_pretrained("hf-hub:just-a-name")
    with pytest.raises(ValueError, match="pins revision 'abc' but revision='def'"):
        from_pretrained("hf-hub:org/name@abc", revision="def")


def test_zoo_names_build_with_their_weights_and_list_as_pretrained():
    trained = occworlds.build_model("cascadeocc-tiny.synthetic")
    assert not trained.training and trained.name == "cascadeocc-tiny"
    same = occworlds.build_model("cascadeocc-tiny", pretrained=True)
    assert all(torch.equal(v, same.state_dict()[k]) for k, v in trained.state_dict().items())
    untrained = occworlds.build_model("cascadeocc-tiny.synthetic", pretrained=False)
    assert untrained.config == trained.config
    assert not all(torch.equal(v, untrained.state_dict()[k]) for k, v in trained.state_dict().items())
    assert occworlds.list_models("cascadeocc-tiny", pretrained=True) == ["cascadeocc-tiny.synthetic"]
    assert occworlds.list_models("*", pretrained=True) == [
        "cascadeocc-tiny.synthetic"
    ]  # the external one is not loadable
    assert "cascadeocc-tiny.synthetic" not in occworlds.list_models("*")  # presets only


def test_configs_are_frozen_and_record_what_was_built():
    model = occworlds.build_model("occworld-tiny", forecaster={"num_heads": 2})
    with pytest.raises(dataclasses.FrozenInstanceError, match=r"'num_heads' cannot change .* \.replace"):
        model.forecaster.cfg.num_heads = 4
    with pytest.raises(TypeError, match="frozen config"):
        model.cfg.tokenizer["codebook_size"] = 4
    assert model.config["forecaster"]["num_heads"] == 2
    swapped = occworlds.build_model(
        "occworld-tiny", tokenizer={"type": "vqvae2", "level_channels": 32}, forecaster={"type": "cascade"}
    )
    assert swapped.config["type"] == "world-model" and swapped.config["preset"] == "occworld-tiny"
    assert swapped.config["tokenizer"]["type"] == "vqvae2" and swapped.config["forecaster"]["type"] == "cascade"
    rebuilt = occworlds.build_model(swapped.config)
    assert rebuilt.config == swapped.config


def test_a_checkpoint_says_what_occupancy_it_expects_and_a_mismatch_says_how_to_adapt(model, tmp_path):
    spec = dataclasses.replace(OccupancySpec.for_grid((64, 64, 8)), ground_layer=0)
    tokenizer = occworlds.build_model("cascadeocc-tiny").tokenizer
    tokenizer.occupancy = spec
    loaded = from_pretrained(tokenizer.save_pretrained(tmp_path / "tok"))
    assert loaded.occupancy == spec
    with pytest.raises(ValueError, match=r"expects \(64, 64, 8\): voxels of 0.4 m over .* Crop \(or pad\)"):
        loaded.encode(torch.zeros(1, 1, 200, 200, 16, dtype=torch.long))
    other = dataclasses.replace(spec, voxel_size=0.5, ground_layer=2)
    with pytest.raises(ValueError, match="voxels of 0.5 m .* resample the data"):
        spec.check_fits(other, "The data")
    with pytest.warns(UserWarning, match="road at layer 2, .* shift the data by -2 layers"):
        spec.check_fits(dataclasses.replace(spec, ground_layer=2), "The data")
    with pytest.raises(ValueError, match="does not fit a tokenizer built for"):
        tokenizer.occupancy = OccupancySpec()


def test_evaluation_refuses_data_of_other_voxels_with_what_differs(tmp_path):
    from occworlds.data import OccupancyWindows, SynthConfig, synthesize
    from occworlds.evaluation import evaluate_reconstruction

    index = synthesize(tmp_path / "data", 1, config=SynthConfig(grid_size=(32, 32, 4), frames=2), progress=False)
    tokenizer = occworlds.build("tokenizer", {"type": "vqvae", "grid_size": [32, 32, 4], "base_channels": 16})
    tokenizer.occupancy = dataclasses.replace(tokenizer.occupancy, voxel_size=0.5)
    frames = OccupancyWindows(index, 1, mode="sequential", next_frame=False)
    with pytest.raises(
        ValueError, match=r"data .* does not fit this model: it has voxels of 0.4 m instead of 0.5 m: resample"
    ):
        evaluate_reconstruction(tokenizer, frames, progress=False)
