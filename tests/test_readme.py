"""The Python examples of the README and of the getting-started page run, and their assertions hold; the
plugin walkthrough of docs/plugins.md works as written."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("page", ["README.md", "docs/getting-started.md"])
def test_python_blocks_run(page, tmp_path, monkeypatch):
    text = (ROOT / page).read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, f"{page} has no Python example"
    monkeypatch.chdir(tmp_path)  # examples write relative paths (data/, pictures)
    namespace: dict = {}  # a page's blocks build on each other
    for block in blocks:
        exec(compile(block, str(ROOT / page), "exec"), namespace)


def test_the_plugin_walkthrough_runs_as_an_installed_plugin(tmp_path, monkeypatch, fresh_registry):
    """docs/plugins.md's whole plugin, its files taken from the page: installed as a distribution with
    its entry point, found by the registry, then its own tests run (the kit, training, save and load)."""
    text = (ROOT / "docs/plugins.md").read_text()
    section = text[text.index("## A whole plugin, from an empty folder") :]
    files = {}
    for body in re.findall(r"```(?:python|toml)\n(.*?)```", section, flags=re.S):
        name = body.splitlines()[0].removeprefix("# ")
        files[name] = body
    assert set(files) == {"pyproject.toml", "occworlds_mine/__init__.py", "tests/test_mine.py"}
    (tmp_path / "occworlds_mine").mkdir()
    (tmp_path / "occworlds_mine" / "__init__.py").write_text(files["occworlds_mine/__init__.py"])
    entry = re.search(r'\[project\.entry-points\."occworlds\.plugins"\]\n(.+)\n', files["pyproject.toml"]).group(1)
    info = tmp_path / "occworlds_mine-0.1.0.dist-info"  # what pip install writes, as far as the registry reads
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: occworlds-mine\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text(f"[occworlds.plugins]\n{entry.replace(chr(34), '')}\n")  # TOML's quotes off
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv(fresh_registry.DISABLE_AUTOLOAD_ENV, raising=False)
    try:
        assert fresh_registry.component_entry("mixer", "mine:decay").provider == "occworlds-mine 0.1.0"
        namespace: dict = {}
        exec(compile(files["tests/test_mine.py"], "test_mine.py", "exec"), namespace)
        namespace["test_the_mixer_and_the_quantizer_conform"]()
        namespace["test_a_world_model_with_both_trains_saves_and_loads"](tmp_path / "run")
    finally:
        sys.modules.pop("occworlds_mine", None)
