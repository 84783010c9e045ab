"""The Python examples of the README and of the getting-started page run, and their assertions hold."""

from __future__ import annotations

import re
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
