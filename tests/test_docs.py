"""Every figure the README and the docs quote agrees with the committed JSON that measured it."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def tables(monkeypatch):
    spec = importlib.util.spec_from_file_location("doc_tables", ROOT / "docs" / "tables.py")
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "doc_tables", module)
    spec.loader.exec_module(module)
    return module


def test_every_doc_figure_is_rendered_from_its_json(tables):
    assert tables.stale() == [], "run `python docs/tables.py` (or fix the JSON)"
    quoted = {m["name"] for page in tables.PAGES for m in tables.MARKER.finditer((ROOT / page).read_text())}
    assert quoted == set(tables.FIGURES)  # every figure is quoted somewhere, none is unknown


def test_a_doc_that_disagrees_with_its_json_is_found(tables, monkeypatch):
    card = json.loads((ROOT / "model_zoo" / "weights" / tables.BUNDLE / "card.json").read_text())
    real = tables._json

    def edited(relative: str) -> dict:
        return (
            {**card, "parameters": card["parameters"] + 200_000} if relative.endswith("card.json") else real(relative)
        )

    monkeypatch.setattr(tables, "_json", edited)
    assert any(line.endswith(": bundle.parameters") for line in tables.stale())
    with pytest.raises(KeyError, match="unknown figure 'bundle.weight'"):
        tables.render("<!-- figure:bundle.weight -->1<!-- /figure -->", "README.md")


def test_the_demos_committed_scores_say_the_sample_is_small(tables):
    text = tables.FIGURES["demo"]()
    assert "Only 3 scenes" in text and "mIoU (present)" in text and "(" in text  # intervals beside the figures
