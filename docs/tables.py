"""Every figure the README and the docs quote, rendered from the committed JSON that measured it.

    python docs/tables.py           # rewrite every figure between its markers
    python docs/tables.py --check   # list the figures that differ from their JSON; exit 1 if any

A figure sits between ``<!-- figure:NAME -->`` and ``<!-- /figure -->`` (inline in a sentence, or a
block of lines), and :data:`FIGURES` says how each NAME is made from which file:

- the bundled model: its card (``model_zoo/weights/<name>/card.json``), the catalogue (size) and its
  evaluation on synthetic-v1 val (``docs/evaluations/<name>.json``, written by ``python benchmarks/bundle.py``);
- the demo: ``docs/evaluations/demo.json``, the ``report.json`` of ``occworlds demo --out demo``;
- the reproduction: ``docs/reproduction/synthetic-v1.json`` (``benchmarks/reproduce.py``), whose
  ``.md`` is rendered whole;
- the benchmarks: ``docs/benchmarks/*.json`` (``benchmarks/inference.py``, ``benchmarks/recipes.py``).

``tests/test_docs.py`` fails when a doc and its JSON disagree.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import sys
from collections.abc import Callable
from functools import cache
from pathlib import Path
from types import ModuleType

from occworlds.metrics import EvaluationReport

ROOT = Path(__file__).resolve().parents[1]
BUNDLE = "cascadeocc-tiny.synthetic"
MARKER = re.compile(r"<!-- figure:(?P<name>[\w.-]+) -->(?P<body>.*?)<!-- /figure -->", re.DOTALL)
PAGES = ("README.md", *(f"docs/{p.name}" for p in sorted((ROOT / "docs").glob("*.md"))))
REPRODUCTION = ROOT / "docs" / "reproduction" / "synthetic-v1.json"


@cache
def _json(relative: str) -> dict:
    return json.loads((ROOT / relative).read_text())


@cache
def _benchmark(name: str) -> ModuleType:
    """A script of benchmarks/, imported: its tables are made by the code that printed them."""
    if str(ROOT / "benchmarks") not in sys.path:  # as when run: the scripts import each other
        sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = sys.modules[name] = importlib.util.module_from_spec(spec)  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _report(name: str) -> EvaluationReport:
    return EvaluationReport.from_dict(_json(f"docs/evaluations/{name}.json"))


# ---- the bundled model ---------------------------------------------------------------------------
def _card() -> dict:
    return _json(f"model_zoo/weights/{BUNDLE}/card.json")


def _entry() -> dict:
    return next(e for e in _json("model_zoo/catalogue.json")["entries"] if e["name"] == BUNDLE)


def _minutes(value: float) -> str:
    return f"{value:.0f}" if value >= 10 else f"{value:.1f}"


# ---- evaluation summaries ------------------------------------------------------------------------
SUMMARY_ROWS = (  # figure, label, scale
    *((f"miou_{c}", f"mIoU {c.replace('mean', 'Avg.')}", 1.0) for c in ("1s", "2s", "3s", "mean")),
    *((f"miou_present_{c}", f"mIoU (present) {c.replace('mean', 'Avg.')}", 1.0) for c in ("1s", "2s", "3s", "mean")),
    *((f"iou_{c}", f"IoU {c.replace('mean', 'Avg.')}", 1.0) for c in ("1s", "2s", "3s", "mean")),
    ("l2_at_mean", "L2 Avg. (m)", 1.0),
    ("collision_at_mean", "Collision Avg. (%)", 100.0),
)


def evaluation_summary(report: EvaluationReport) -> str:
    """A forecasting evaluation in a doc: figures down, the model and its reference rows across, each
    figure with its 95 % interval; then the report's own notes on reading it and its paired differences."""
    rows = [report, *report.references]
    absent = any(report.forecasting.absent) if report.forecasting else False
    lines = [
        "| " + " | ".join(["", *(f"`{r.name}`" if r is report else r.name for r in rows)]) + " |",
        "|---|" + "---:|" * len(rows),
    ]
    figures = [(r.forecast_row() | (r.planning.values if r.planning else {}), r.intervals()) for r in rows]
    for key, label, scale in SUMMARY_ROWS:
        if key.startswith("miou_present") and not absent:
            continue
        cells = []
        for values, intervals in figures:
            value, span = values.get(key), intervals.get(key)
            text = "-" if value is None else f"{value * scale:.2f}"
            if value is not None and span is not None:
                text += f" ({span[0] * scale:.1f}–{span[1] * scale:.1f})"
            cells.append(text)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    notes = [report.protocol(), *report.reading_notes(), report.differences_sentence().replace(" are in bold", "")]
    return "\n".join(lines) + "\n\n" + "\n\n".join(note for note in notes if note)


def differences(report: EvaluationReport) -> str:
    """The paired differences of the model from each reference row, as the report prints them."""
    lines = report.differences_table()
    return "\n".join(line for line in lines if line and not line.startswith("Differences beyond"))


# ---- the reproduction ----------------------------------------------------------------------------
def reproduction_forecast() -> str:
    """The paper's four rows, the references and `occworld` fed the true ego future, averages per horizon."""
    reproduce = _benchmark("reproduce")
    results = _json(str(REPRODUCTION.relative_to(ROOT)))["results"]
    rows = {
        name: reproduce.summarize(results["forecasting"][name], reproduce.forecast_metrics) for name in reproduce.ROWS
    }
    rows |= {name: reproduce.summarize(r, reproduce.forecast_metrics) for name, r in results["reference"].items()}
    truth = "occworld" + reproduce.GT_SUFFIX
    rows[truth] = reproduce.summarize(results["forecasting"][truth], reproduce.forecast_metrics)
    head = ["", "mIoU 1 s", "2 s", "3 s", "Avg.", "IoU 1 s", "2 s", "3 s", "Avg.", "L2 Avg. (m)", "FPS"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for name, s in rows.items():
        cells = [reproduce.cell(s, f"{m}_{h}") for m in ("miou", "iou") for h in reproduce.HORIZONS]
        fps = s.cells.get("fps")
        cells += [
            reproduce.cell(s, "l2_at_mean"),
            "-" if fps is None or name in results["reference"] else f"{fps[0]:.1f}",
        ]
        label = name if name in results["reference"] else f"`{name}`"
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def reproduction_reconstruction() -> str:
    reproduce = _benchmark("reproduce")
    results = _json(str(REPRODUCTION.relative_to(ROOT)))["results"]["reconstruction"]
    said = []
    for name in ("vqvae", "vqvae2"):
        s = reproduce.summarize(results[name], reproduce.reconstruction_metrics)
        seeds = " / ".join(f"{r['reconstruction']['miou'][0]:.2f}" for r in results[name])
        said.append(f"`{name}` mIoU {reproduce.cell(s, 'miou')} (IoU {reproduce.cell(s, 'iou')}; seeds {seeds})")
    return ", ".join(said)


# ---- the benchmarks ------------------------------------------------------------------------------
def _recipes() -> dict:
    return _json("docs/benchmarks/recipes-epyc.json")


def _forecast_seconds(preset: str, precision: str) -> Callable[[], str]:
    """One full-size forecast's seconds, from the 2-thread run of benchmarks/inference.py."""

    def seconds() -> str:
        rows = _json("docs/benchmarks/inference-cpu.json")["presets"][preset]
        return f"{next(r for r in rows if r['precision'] == precision)['seconds']['forecast']:.1f} s"

    return seconds


def _inference(name: str) -> str:
    return "\n" + _benchmark("inference").tables(_json(f"docs/benchmarks/{name}")) + "\n"


def reproduction_families() -> str:
    """Every row side by side (the reproduction's own table of families)."""
    reproduce = _benchmark("reproduce")
    report = _json(str(REPRODUCTION.relative_to(ROOT)))
    results = report["results"]
    rows = {name: reproduce.summarize(r, reproduce.forecast_metrics) for name, r in results["forecasting"].items()}
    for name, r in results["reference"].items():
        rows[name] = reproduce.summarize(r, reproduce.forecast_metrics)
        rows[name].cells.update(fps=None, memory_mb=None)
    return "\n".join(reproduce.families_table(report, rows)[3:])  # the table, without the page's heading


FIGURES: dict[str, Callable[[], str]] = {
    "bundle.parameters": lambda: f"{_card()['parameters'] / 1e6:.1f} M",
    "bundle.parameters.exact": lambda: f"{_card()['parameters']:,}",
    "bundle.size": lambda: f"{_entry()['size_bytes'] / 1e6:.1f} MB",
    "bundle.world-model-steps": lambda: f"{_card()['training']['steps']:,}",
    "bundle.minutes": lambda: _minutes(_recipes()["bundle"]["minutes"]),
    "bundle.val": lambda: "\n" + evaluation_summary(_report(BUNDLE)) + "\n",
    "bundle.val.differences": lambda: "\n" + differences(_report(BUNDLE)) + "\n",
    "demo": lambda: "\n" + evaluation_summary(_report("demo")) + "\n",
    "recipe.data.minutes": lambda: _minutes(_recipes()["data"]["minutes"]),
    "recipe.tokenizer.minutes": lambda: _minutes(_recipes()["tokenizer"]["minutes"]),
    "recipe.tokenizer.steps": lambda: f"{_recipes()['tokenizer']['recipe_steps']:,}",
    "recipe.world-model.minutes": lambda: _minutes(_recipes()["world-model"]["minutes"]),
    "recipe.world-model.steps": lambda: f"{_recipes()['world-model']['recipe_steps']:,}",
    "recipe.training": lambda: _benchmark("recipes").training_table(_recipes()) + "\n",
    "reproduction.forecast": lambda: "\n" + reproduction_forecast() + "\n",
    "reproduction.reconstruction": reproduction_reconstruction,
    "reproduction.families": lambda: "\n" + reproduction_families() + "\n",
    **{
        f"inference.{preset}.{precision}": _forecast_seconds(preset, precision)
        for preset in ("occworld", "cascadeocc")
        for precision in ("fp32", "bf16")
    },
    "inference.cpu": lambda: _inference("inference-cpu.json"),
    "inference.epyc": lambda: _inference("inference-epyc.json"),
}


def render(text: str, where: str) -> str:
    """`text` with every figure between its markers made again from its JSON."""

    def figure(match: re.Match[str]) -> str:
        name = match["name"]
        if name not in FIGURES:
            raise KeyError(f"{where}: unknown figure {name!r}; the figures are {', '.join(FIGURES)}.")
        return f"<!-- figure:{name} -->{FIGURES[name]()}<!-- /figure -->"

    return MARKER.sub(figure, text)


def stale() -> list[str]:
    """Every figure (page: name) whose text differs from what its JSON renders, and the pages rendered whole
    (the reproduction's tables, each saved evaluation's)."""
    out = []
    for page in PAGES:
        text = (ROOT / page).read_text()
        fresh = {m["name"]: m["body"] for m in MARKER.finditer(render(text, page))}
        out += [f"{page}: {m['name']}" for m in MARKER.finditer(text) if fresh[m["name"]] != m["body"]]
    tables = _benchmark("reproduce").tables(json.loads(REPRODUCTION.read_text()))
    if REPRODUCTION.with_suffix(".md").read_text() != tables:
        out.append(f"{REPRODUCTION.with_suffix('.md').relative_to(ROOT)}: the whole page")
    for saved in sorted((ROOT / "docs" / "evaluations").glob("*.json")):  # each report's tables beside it
        if saved.with_suffix(".md").read_text() != EvaluationReport.load(saved).to_markdown() + "\n":
            out.append(f"{saved.with_suffix('.md').relative_to(ROOT)}: the whole page")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="list the figures that differ; write nothing")
    args = parser.parse_args()
    if args.check:
        differ = stale()
        print("\n".join(differ) or "every figure matches its JSON")
        sys.exit(1 if differ else 0)
    for page in PAGES:
        path = ROOT / page
        path.write_text(render(path.read_text(), page))
    REPRODUCTION.with_suffix(".md").write_text(_benchmark("reproduce").tables(json.loads(REPRODUCTION.read_text())))
    for saved in (ROOT / "docs" / "evaluations").glob("*.json"):
        EvaluationReport.load(saved).save(saved)


if __name__ == "__main__":
    main()
