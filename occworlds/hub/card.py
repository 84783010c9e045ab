"""The model card of a checkpoint: ``huggingface_hub.ModelCard`` from the package's template and the
checkpoint's facts (card.json), with the Hub's metadata (licence, datasets, ``model-index``)."""

from __future__ import annotations

import re
from pathlib import Path

from huggingface_hub import ModelCard, ModelCardData

from ..cards import CITATION, eval_results, results_markdown
from .format import CheckpointInfo
from .zoo import default_zoo

__all__ = ["card_name", "model_card"]

SPDX = re.compile(r"^[a-z0-9][a-z0-9.\-]*$")  # a licence id the Hub knows (apache-2.0, mit, cc-by-4.0, ...)

CARD_TEMPLATE = (Path(__file__).parents[1] / "model_card.md").read_text(encoding="utf-8")


def _licence(text: str) -> dict[str, str]:
    """The card's licence fields: an SPDX-like id as it is, any other text as ``other`` with a slug."""
    if SPDX.match(text):
        return {"license": text}
    slug = re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")[:48].strip("-") or "custom"
    return {"license": "other", "license_name": slug}


def model_card(info: CheckpointInfo, load_name: str) -> ModelCard:
    """The Hub model card of a checkpoint; its usage snippet loads it as `load_name`."""
    card = info.card
    name = card.get("name") or info.config.get("preset") or info.config["type"]
    datasets = list(card.get("datasets", []))
    results = card.get("results", [])
    licence = card.get("license", "apache-2.0")
    data = ModelCardData(
        library_name="occworlds",
        tags=["occupancy", "world-model", "autonomous-driving", "occworlds", info.kind],
        datasets=datasets or None,
        model_name=name,
        eval_results=eval_results(results) or None,
        **_licence(licence),
    )
    return ModelCard.from_template(
        card_data=data,
        template_str=CARD_TEMPLATE,
        name=name,
        title=card.get("title") or name,
        description=card.get("description", f"An occworlds {info.kind}."),
        load_name=load_name,
        kind=info.kind,
        architecture=info.config["type"],
        preset=info.config.get("preset"),
        occupancy=info.occupancy,
        library_version=info.library_version,
        format_version=info.format_version,
        licence=licence,
        training_data=card.get("training_data"),
        training={k: v for k, v in card.get("training", {}).items() if not isinstance(v, dict)},
        results=results_markdown(results, name),
        limitations=card.get("limitations", []),
        citation=CITATION,
        components=info.components,
        plugins=info.plugins,
    )


def card_name(folder: Path) -> str:
    """How a card's usage snippet names a saved folder: its zoo name when it is a bundled entry."""
    catalogue = default_zoo()
    for entry in catalogue.entries.values():
        if entry.status == "bundled" and (catalogue.root / entry.path).resolve() == folder.resolve():
            return entry.name
    return str(folder)
