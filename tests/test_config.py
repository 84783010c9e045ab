"""Configs: validation with clear errors, specs resolved only through registries, files."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest

import occworlds
from occworlds.config import Config, ConfigError, build, load_config_file, resolve_spec
from occworlds.mixers import TemporalMixer


@pytest.fixture
def toy(fresh_registry):
    @occworlds.register("mixer", "toy")
    class Toy(TemporalMixer):
        @dataclass(kw_only=True)
        class Config(Config):
            dim: int
            num_heads: int = 8
            dropout: float = 0.0
            sizes: tuple[int, ...] = (1, 2)
            mode: str = "a"
            extra: dict | None = None

        def __init__(self, config=None, /, **fields):
            super().__init__(config, **fields)

        def forward(self, query, context):
            return query

    return Toy


def test_build_from_name_dict_and_overrides(toy):
    module = build("mixer", {"type": "toy", "num_heads": 4}, dim=16)
    assert isinstance(module, toy)
    assert module.cfg.num_heads == 4 and module.cfg.dim == 16
    assert module.config == {
        "type": "toy",
        "dim": 16,
        "num_heads": 4,
        "dropout": 0.0,
        "sizes": [1, 2],
        "mode": "a",
        "extra": None,
    }
    assert build("mixer", module.config).config == module.config
    assert build("mixer", "toy", dim=3).cfg.dim == 3


def test_json_lists_become_tuples(toy):
    module = build("mixer", json.loads('{"type": "toy", "dim": 2, "sizes": [3, 4, 5]}'))
    assert module.cfg.sizes == (3, 4, 5)


def test_unknown_field_has_did_you_mean(toy):
    with pytest.raises(ConfigError, match=r"mixer 'toy' has no field 'num_head'. Did you mean 'num_heads'\?"):
        build("mixer", {"type": "toy", "num_head": 4, "dim": 2})


def test_wrong_type_names_field_value_and_expectation(toy):
    with pytest.raises(ConfigError, match=r"mixer 'toy'.num_heads = 'four' is not int"):
        build("mixer", {"type": "toy", "num_heads": "four", "dim": 2})
    with pytest.raises(ConfigError, match=r"dim = True is not int"):
        build("mixer", {"type": "toy", "dim": True})


def test_missing_structural_field(toy):
    with pytest.raises(ConfigError, match=r"mixer 'toy' needs 'dim'"):
        build("mixer", "toy")


def test_spec_needs_type(toy):
    with pytest.raises(ConfigError, match=r"needs a 'type'"):
        build("mixer", {"dim": 3})
    with pytest.raises(occworlds.UnknownComponentError, match=r"Did you mean 'toy'"):
        build("mixer", {"type": "tyo", "dim": 3})


def test_resolve_spec_fills_defaults_but_not_structural(toy):
    spec = resolve_spec("mixer", {"type": "toy", "num_heads": 2})
    assert spec == {"type": "toy", "num_heads": 2, "dropout": 0.0, "sizes": [1, 2], "mode": "a", "extra": None}


def test_a_spec_may_not_set_structural_fields(toy):
    """The enclosing component sets them; a value in the spec would be ignored yet kept in the config."""
    with pytest.raises(ConfigError, match="mixer 'toy': dim is set by the component that builds it"):
        resolve_spec("mixer", {"type": "toy", "dim": 7})
    with pytest.raises(ConfigError, match="mixer 'plain': dim is set by the component that builds it"):
        occworlds.build_model("occworld-tiny", forecaster={"mixer": {"type": "plain", "dim": 7}})
    assert build("mixer", "toy", dim=7).cfg.dim == 7  # as its enclosing component builds it


def test_a_part_of_another_type_keeps_the_presets_kind_wide_fields_and_takes_its_own_size():
    tiny = occworlds.get_config("occworld-tiny")
    swapped = occworlds.get_config({"type": "occworld-tiny", "tokenizer": "vqvae2"})["tokenizer"]
    assert swapped["type"] == "vqvae2"
    assert swapped["grid_size"] == tiny["tokenizer"]["grid_size"] == [64, 64, 8]  # every tokenizer has a grid
    assert swapped["quantizer"] == tiny["tokenizer"]["quantizer"]  # ... and a quantizer
    assert swapped["level_channels"] == 32  # VQ-VAE-2's own tiny size (VQVAE2.sizes)
    same = occworlds.get_config({"type": "cascadeocc-tiny", "tokenizer": "vqvae2"})["tokenizer"]
    assert same == occworlds.get_config("cascadeocc-tiny")["tokenizer"]  # the preset's own type: merged, not replaced


def test_component_kwargs_and_replace(toy):
    module = toy(dim=5)
    assert module.cfg.replace(num_heads=1).num_heads == 1
    with pytest.raises(ConfigError, match="no field"):
        toy(dim=5, heads=2)


def test_load_config_files(tmp_path):
    (tmp_path / "a.yaml").write_text("type: toy\ndim: 3\nsizes: [1, 2]\n")
    (tmp_path / "b.json").write_text('{"type": "toy", "dim": 3}')
    (tmp_path / "c.yaml").write_text("type: [unclosed\n")
    (tmp_path / "d.toml").write_text("x = 1\n")
    (tmp_path / "e.yaml").write_text("- 1\n- 2\n")
    assert load_config_file(tmp_path / "a.yaml") == {"type": "toy", "dim": 3, "sizes": [1, 2]}
    assert load_config_file(tmp_path / "b.json")["dim"] == 3
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config_file(tmp_path / "c.yaml")
    with pytest.raises(ConfigError, match="unknown format '.toml'"):
        load_config_file(tmp_path / "d.toml")
    with pytest.raises(ConfigError, match="mapping at the top"):
        load_config_file(tmp_path / "e.yaml")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_config_file(tmp_path / "missing.json")


def test_yaml_python_tags_are_refused(tmp_path):
    (tmp_path / "evil.yaml").write_text("type: !!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config_file(tmp_path / "evil.yaml")
