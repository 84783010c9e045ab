"""Registries: registration, duplicates, unknown names, and plugin discovery through real entry points."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest

import occworlds
from occworlds import registry


class Dummy:
    pass


def test_register_and_lookup(fresh_registry):
    occworlds.register("tokenizer", "test-tok")(Dummy)
    assert registry.lookup("tokenizer", "test-tok") is Dummy
    assert "test-tok" in occworlds.list_components("tokenizer")
    assert occworlds.list_components("tokenizer", "test-*") == ["test-tok"]
    assert Dummy.registered_name == "test-tok"


def test_duplicate_raises_naming_both_and_override_replaces(fresh_registry):
    occworlds.register("mixer", "dup")(Dummy)

    class Other:
        pass

    with pytest.raises(occworlds.DuplicateComponentError, match=r"already registered by .*Dummy.*override=True"):
        occworlds.register("mixer", "dup")(Other)
    occworlds.register("mixer", "dup", override=True)(Other)
    assert registry.lookup("mixer", "dup") is Other


def test_unknown_name_suggests_and_lists(fresh_registry):
    occworlds.register("tokenizer", "vqvae2", override=True)(Dummy)
    with pytest.raises(occworlds.UnknownComponentError) as info:
        registry.lookup("tokenizer", "vqvae3")
    message = str(info.value)
    assert message.startswith("Unknown tokenizer 'vqvae3'. Did you mean 'vqvae2'? Available: ")
    assert "vqvae2" in message.split("Available: ")[1]
    assert isinstance(info.value, KeyError)


def test_a_plugin_namespace_takes_a_colon_and_the_old_dot_still_works_with_a_warning(fresh_registry):
    occworlds.register("mixer", "mypkg:new")(Dummy)
    assert registry.lookup("mixer", "mypkg:new") is Dummy

    class Old:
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
    for name in ("occ_good_plugin", "occ_bad_plugin"):
        sys.modules.pop(name, None)


GOOD = """
import occworlds

def register():
    @occworlds.register("tokenizer", "goodplug:tok")
    class GoodTok:
        pass
"""


def test_plugin_discovered_lazily_through_entry_point(plugin_path, monkeypatch):
    monkeypatch.delenv(registry.DISABLE_AUTOLOAD_ENV, raising=False)
    _fake_distribution(plugin_path, "occ-good-plugin", "occ_good_plugin", GOOD, "goodplug = occ_good_plugin:register")
    assert "occ_good_plugin" not in sys.modules  # nothing imported before the first lookup
    assert "goodplug:tok" in occworlds.list_components("tokenizer")
    entry = registry.component_entry("tokenizer", "goodplug:tok")
    assert entry.plugin == "goodplug"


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
