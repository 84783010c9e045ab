"""Registries: registration and its rules, duplicates, unknown names, providers, and plugin discovery
through real entry points."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

import occworlds
from occworlds import registry
from occworlds.mixers import TemporalMixer
from occworlds.tokenizers import VQVAE


class Dummy(TemporalMixer):
    pass


class DummyTokenizer(VQVAE):
    pass


def test_register_and_lookup(fresh_registry):
    occworlds.register("tokenizer", "test-tok")(DummyTokenizer)
    assert registry.lookup("tokenizer", "test-tok") is DummyTokenizer
    assert "test-tok" in occworlds.list_components("tokenizer")
    assert occworlds.list_components("tokenizer", "test-*") == ["test-tok"]
    assert DummyTokenizer.registered_name == "test-tok"
    entry = registry.component_entry("tokenizer", "test-tok")
    assert (entry.distribution, entry.provider) == (None, f"local code ({__name__})")  # a test is no distribution
    core = registry.component_entry("tokenizer", "vqvae")
    assert (core.distribution, core.version) == ("occworlds", occworlds.__version__)


def test_a_class_must_subclass_its_kinds_base(fresh_registry):
    class Module(torch.nn.Module):  # a plain module is not a mixer
        pass

    with pytest.raises(registry.RegistrationError, match=r"is not a occworlds.mixers.base.TemporalMixer. Subclass"):
        occworlds.register("mixer", "plain-module")(Module)
    with pytest.raises(registry.RegistrationError, match="is not a occworlds.tokenizers.base.Tokenizer"):
        occworlds.register("tokenizer", "mixer-as-tokenizer")(Dummy)
    with pytest.raises(registry.RegistrationError, match="a model preset is a function"):
        occworlds.register("model", "a-class")(Dummy)


def test_duplicate_raises_naming_both_and_override_replaces(fresh_registry):
    occworlds.register("mixer", "dup")(Dummy)

    class Other(TemporalMixer):
        pass

    with pytest.raises(occworlds.DuplicateComponentError, match=r"already registered by .*Dummy.*override=True"):
        occworlds.register("mixer", "dup")(Other)
    occworlds.register("mixer", "dup", override=True)(Other)
    assert registry.lookup("mixer", "dup") is Other


def test_unknown_name_suggests_and_lists(fresh_registry):
    occworlds.register("tokenizer", "vqvae2", override=True)(DummyTokenizer)
    with pytest.raises(occworlds.UnknownComponentError) as info:
        registry.lookup("tokenizer", "vqvae3")
    message = str(info.value)
    assert message.startswith("Unknown tokenizer 'vqvae3'. Did you mean 'vqvae2'? Available: ")
    assert "vqvae2" in message.split("Available: ")[1]
    assert isinstance(info.value, KeyError)


def test_a_plugin_namespace_takes_a_colon_and_the_old_dot_still_works_with_a_warning(fresh_registry):
    occworlds.register("mixer", "mypkg:new")(Dummy)
    assert registry.lookup("mixer", "mypkg:new") is Dummy

    class Old(TemporalMixer):
        pass

    with pytest.warns(DeprecationWarning, match="'mypkg:old'"):
        occworlds.register("mixer", "mypkg.old")(Old)
    assert Old.registered_name == "mypkg:old" and "mypkg.old" not in occworlds.list_components("mixer")
    with pytest.warns(DeprecationWarning, match="now written with a colon"):
        assert registry.lookup("mixer", "mypkg.old") is Old
    assert registry.entry_of(Old).kind == "mixer"
    with pytest.raises(occworlds.UnknownComponentError, match="not registered"):
        registry.entry_of(Dummy.__class__)


def test_unknown_kind_and_bad_name():
    with pytest.raises(ValueError, match="Unknown component kind 'tokeniser'. Did you mean 'tokenizer'"):
        occworlds.list_components("tokeniser")
    with pytest.raises(ValueError, match="Invalid tokenizer name 'Bad Name'"):
        occworlds.register("tokenizer", "Bad Name")


def _fake_distribution(root: Path, dist: str, module: str, body: str, entry: str) -> None:
    """A minimal installed distribution: a module plus a .dist-info with its entry point."""
    (root / f"{module}.py").write_text(textwrap.dedent(body))
    info = root / f"{dist}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[occworlds.plugins]\n{entry}\n")


@pytest.fixture
def plugin_path(tmp_path, monkeypatch, fresh_registry):
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    for name in ("occ_good_plugin", "occ_bad_plugin", "occ_gru_plugin"):
        sys.modules.pop(name, None)


GOOD = """
import occworlds
from occworlds.tokenizers import VQVAE

def register():
    @occworlds.register("tokenizer", "goodplug:tok")
    class GoodTok(VQVAE):
        pass
"""


def test_plugin_discovered_lazily_through_entry_point(plugin_path, monkeypatch):
    monkeypatch.delenv(registry.DISABLE_AUTOLOAD_ENV, raising=False)
    _fake_distribution(plugin_path, "occ-good-plugin", "occ_good_plugin", GOOD, "goodplug = occ_good_plugin:register")
    assert "occ_good_plugin" not in sys.modules  # nothing imported before the first lookup
    assert "goodplug:tok" in occworlds.list_components("tokenizer")
    entry = registry.component_entry("tokenizer", "goodplug:tok")
    assert (entry.plugin, entry.distribution, entry.version) == ("goodplug", "occ-good-plugin", "0.1")
    assert entry.provider == "occ-good-plugin 0.1"


@pytest.mark.parametrize(
    "name, message",
    [
        (
            "gru",
            r"'gru' from occ-gru-plugin: a plugin's names carry its namespace .* Register it as 'occ-gru-plugin:gru'",
        ),
        ("wavenet:gru", r"'wavenet:gru' from occ-gru-plugin: the namespace 'wavenet' belongs to occworlds-wavenet"),
    ],
)
def test_a_plugin_registers_in_its_own_namespace_only(plugin_path, monkeypatch, name, message):
    monkeypatch.delenv(registry.DISABLE_AUTOLOAD_ENV, raising=False)
    body = f"""
    import occworlds
    from occworlds.mixers.plain import PlainMixer

    occworlds.register("mixer", {name!r})(type("GRU", (PlainMixer,), {{}}))
    """
    _fake_distribution(plugin_path, "occ-gru-plugin", "occ_gru_plugin", body, "gru = occ_gru_plugin")
    with pytest.warns(RuntimeWarning, match=message):  # a broken plugin is reported, the core goes on
        occworlds.list_components("mixer")
    assert name not in occworlds.list_components("mixer")


def test_local_code_may_use_a_free_namespace_but_not_a_plugins(fresh_registry):
    occworlds.register("mixer", "scratch:mine")(Dummy)
    fresh_registry._owners()["taken"] = "occworlds-wavenet"
    with pytest.raises(registry.RegistrationError, match="the namespace 'taken' belongs to occworlds-wavenet"):
        occworlds.register("mixer", "taken:mine")(Dummy)
    occworlds.register("mixer", "taken:mine", override=True)(Dummy)  # on purpose


def test_failing_plugin_is_reported_and_core_survives(plugin_path, monkeypatch):
    monkeypatch.delenv(registry.DISABLE_AUTOLOAD_ENV, raising=False)
    _fake_distribution(
        plugin_path,
        "occ-bad-plugin",
        "occ_bad_plugin",
        "raise ImportError('no fancy_cuda_op')\n",
        "badplug = occ_bad_plugin",
    )
    with pytest.warns(RuntimeWarning, match=r"plugin 'badplug' \(distribution 'occ-bad-plugin'\) failed to load"):
        names = occworlds.list_components("mixer")
    assert isinstance(names, list)
    failures = occworlds.plugin_failures()
    assert "no fancy_cuda_op" in failures["badplug"].error
    with pytest.raises(occworlds.UnknownComponentError, match=r"Plugins that failed to load: plugin 'badplug'"):
        registry.lookup("mixer", "nope")


def test_autoload_can_be_disabled(plugin_path, monkeypatch):
    monkeypatch.setenv(registry.DISABLE_AUTOLOAD_ENV, "1")
    _fake_distribution(plugin_path, "occ-good-plugin", "occ_good_plugin", GOOD, "goodplug = occ_good_plugin:register")
    assert "goodplug:tok" not in occworlds.list_components("tokenizer")
    assert "occ_good_plugin" not in sys.modules


def _plugin_registering(name: str) -> str:
    return f"""
import occworlds
from occworlds.mixers.plain import PlainMixer

def register():
    occworlds.register("mixer", {name!r})(type("Mixer", (PlainMixer,), {{}}))
"""


@pytest.mark.parametrize("squatter_first", [True, False], ids=["squatter-first", "owner-first"])
def test_a_squatter_is_refused_in_either_load_order_and_the_owner_loads(
    tmp_path, monkeypatch, fresh_registry, squatter_first
):
    """Ownership is read from the metadata, not from who loads first: the distribution named after a
    namespace owns it even when a squatter that declares it (its entry point's name) comes first on sys.path."""
    monkeypatch.delenv(registry.DISABLE_AUTOLOAD_ENV, raising=False)
    owner, squatter = tmp_path / "owner", tmp_path / "squatter"
    owner.mkdir(), squatter.mkdir()
    _fake_distribution(owner, "occworlds-tree", "occ_tree", _plugin_registering("tree:oak"), "tree = occ_tree:register")
    _fake_distribution(
        squatter, "occ-squat", "occ_squat", _plugin_registering("tree:evil"), "tree = occ_squat:register"
    )
    for folder in (owner, squatter) if squatter_first else (squatter, owner):  # the last prepended comes first
        monkeypatch.syspath_prepend(str(folder))
    try:
        message = r"'tree:evil' from occ-squat: the namespace 'tree' belongs to occworlds-tree\. .* 'occ-squat:evil'"
        with pytest.warns(RuntimeWarning, match=message):
            mixers = occworlds.list_components("mixer")
        assert "tree:oak" in mixers and "tree:evil" not in mixers
        assert registry.component_entry("mixer", "tree:oak").distribution == "occworlds-tree"
    finally:
        for module in ("occ_tree", "occ_squat"):
            sys.modules.pop(module, None)


def test_a_namespace_declared_by_two_and_named_after_neither_is_no_ones(tmp_path, monkeypatch, fresh_registry):
    monkeypatch.delenv(registry.DISABLE_AUTOLOAD_ENV, raising=False)
    for dist, module in (("occ-first", "occ_first"), ("occ-second", "occ_second")):
        folder = tmp_path / dist
        folder.mkdir()
        _fake_distribution(folder, dist, module, _plugin_registering("shared:mixer"), f"shared = {module}:register")
        monkeypatch.syspath_prepend(str(folder))
    try:
        with pytest.warns(RuntimeWarning, match=r"declared by occ-first and occ-second and named after none of them"):
            assert "shared:mixer" not in occworlds.list_components("mixer")
    finally:
        for module in ("occ_first", "occ_second"):
            sys.modules.pop(module, None)


def test_local_code_cannot_take_an_installed_plugins_namespace_before_plugins_load(fresh_registry):
    assert not fresh_registry._plugins_loaded
    with pytest.raises(
        registry.RegistrationError, match="the namespace 'fsq' belongs to occworlds-fsq, which is installed"
    ):
        occworlds.register("mixer", "fsq:mine")(Dummy)


def test_a_lookup_before_the_families_are_imported_says_what_to_import():
    script = (
        "from occworlds.config import build\nfrom occworlds.registry import UnknownComponentError\n"
        "try:\n    build('mixer', 'plain', dim=8, context_dim=8, num_heads=2)\n"
        "except UnknownComponentError as error:\n    print(error)\n"
    )
    env = {**os.environ, "OCCWORLDS_DISABLE_PLUGIN_AUTOLOAD": "1"}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    assert "No built-in mixer is registered yet: import occworlds.models" in done.stdout, done.stderr


def test_a_world_model_subclass_registers_as_a_model_and_loads_back_as_itself(fresh_registry, tmp_path):
    from occworlds.models import WorldModel

    @occworlds.register("model", "mine:world-model")
    class MyWorldModel(WorldModel):
        """A world model of a plugin's: the composition, built and saved under its own name."""

    config = {**occworlds.get_config("occworld-tiny"), "type": "mine:world-model"}
    model = occworlds.build("model", config)
    assert type(model) is MyWorldModel and model.config["type"] == "mine:world-model"
    model.save_pretrained(tmp_path / "mine")
    assert type(occworlds.from_pretrained(tmp_path / "mine")) is MyWorldModel
