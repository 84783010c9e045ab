"""How the bundled model is made (maintainers): evaluate a trained world model on held-out scenes,
store it in float16 under ``weights/<name>/`` and write its catalogue entry with sha256 and metrics.

The bundled model is the ``cascadeocc`` row of seed 0 in the synthetic-v1 reproduction
(``benchmarks/reproduce.py``), which trains it with the recipes below:

    occworlds data benchmark synthetic-v1 --out data/synthetic-v1
    occworlds train tokenizer --config recipes/synthetic-v1/tokenizer.yaml --set model.type=cascadeocc-tiny \
        --set out=runs/synthetic-v1/seed-0/tokenizer-vqvae2
    occworlds train world-model --config recipes/synthetic-v1/world-model.yaml --set model.type=cascadeocc-tiny \
        --set out=runs/synthetic-v1/seed-0/cascadeocc --tokenizer runs/synthetic-v1/seed-0/tokenizer-vqvae2/final
    python benchmarks/bundle.py runs/synthetic-v1/seed-0/cascadeocc/final --val data/synthetic-v1/val
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import torch

from occworlds import from_pretrained, save_pretrained
from occworlds._io import sha256_file
from occworlds.cards import limitations
from occworlds.data import OccupancyWindows, dataset_of
from occworlds.evaluation import REFERENCES, evaluate_forecasting, evaluate_reconstruction, evaluate_references
from occworlds.hub import ZOO_ROOT, ZooEntry, read_checkpoint
from occworlds.metrics import EvaluationReport

NAME = "cascadeocc-tiny.synthetic"
RECIPES = ("recipes/synthetic-v1/tokenizer.yaml", "recipes/synthetic-v1/world-model.yaml")
HORIZONS = ("1s", "2s", "3s", "mean")
EVALUATIONS = Path(__file__).resolve().parents[1] / "docs" / "evaluations"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", help="the trained world model folder (<world-model run>/final)")
    parser.add_argument("--val", required=True, help="held-out synthetic scenes")
    args = parser.parse_args()

    training = read_checkpoint(args.model).card["training"]
    source = from_pretrained(args.model)
    parameters = sum(p.numel() for p in source.parameters())
    folder = ZOO_ROOT / "weights" / NAME
    card = {
        "name": NAME,
        "title": "CascadeOcc-tiny on the synthetic world (synthetic-v1): occworlds' bundled model",
        "description": (
            f"CascadeOcc at CPU size (cascadeocc-tiny: 64 x 64 x 8 grid, {parameters / 1e6:.1f} M parameters) "
            "trained on occworlds' synthetic driving world; the package's offline default. Not a model of real "
            "driving: a working example and a test fixture."
        ),
        "license": "apache-2.0",
        "training_data": "synthetic-v1 train: occworlds' synthetic world, scenes 0-23 (seed 0), 40 frames each at 2 Hz",
        "datasets": ["synthetic-v1"],
        "parameters": parameters,
        "training": training,
        "limitations": [
            *limitations(
                "synthetic-v1 train (24 synthetic scenes on a 64 x 64 x 8 grid)",
                f"{parameters / 1e6:.1f} M parameters and {training['steps']} world-model steps on two CPU cores",
            ),
            "Not a model of real driving: it has never seen Occ3D, nuScenes or any real sensor data.",
        ],
    }
    dataset = dataset_of(args.val)
    with tempfile.TemporaryDirectory() as tmp:
        # Measure what ships: the float16-stored weights, loaded back.
        stored = save_pretrained(source, Path(tmp) / NAME, dtype=torch.float16)
        model = from_pretrained(stored)
        windows = OccupancyWindows(args.val, 11, mode="sequential")
        frames = OccupancyWindows(args.val, 1, mode="sequential", next_frame=False)
        recon = evaluate_reconstruction(model.tokenizer, frames, progress=False)
        # The model, and the reference rows (copy-last, copy-warped) on the same windows beside it: the
        # card's model-index holds the model's own results only.
        forecast = evaluate_forecasting(model, windows, progress=False, name=NAME)
        forecast.references = evaluate_references(windows, REFERENCES, progress=False)
        card["results"] = recon.card_results(dataset) + forecast.card_results(dataset)
        save_pretrained(model, folder, card=card, dtype=torch.float16, overwrite_card=True)
    forecast.save(EVALUATIONS / f"{NAME}.json")  # every figure, per scene: what the docs quote (docs/tables.py)
    metrics = {
        "data": f"{args.val}: every 11-frame window whose next frame exists",
        "reconstruction_miou_iou": [round(recon.reconstruction.miou[0], 2), round(recon.reconstruction.iou[0], 2)],
        **_forecast_metrics(forecast),
        "references": {r.name: _forecast_metrics(r) for r in forecast.references},
    }
    weights = folder / "model.safetensors"
    entry = ZooEntry(
        name=NAME,
        architecture="cascadeocc-tiny",
        status="bundled",
        path=f"weights/{NAME}",
        sha256=sha256_file(weights),
        size_bytes=weights.stat().st_size,
        default=True,
        recipe=RECIPES,
        metrics=metrics,
        occupancy=model.occupancy.to_dict(),
        metrics_command=f"occworlds eval --checkpoint {NAME} --data {args.val} --task forecast",
        **{k: card[k] for k in ("description", "license", "training_data")},
    )
    catalogue_path = ZOO_ROOT / "catalogue.json"
    catalogue = json.loads(catalogue_path.read_text())
    catalogue["entries"] = [e for e in catalogue["entries"] if e["name"] != NAME] + [entry.to_dict()]
    catalogue_path.write_text(json.dumps(catalogue, indent=2) + "\n")
    print(json.dumps(entry.to_dict(), indent=2))


def _forecast_metrics(report: EvaluationReport) -> dict[str, list[float]]:
    row, plan = report.forecast_row(), report.planning
    out = {f"forecast_{m}_1s_2s_3s_avg": [round(row[f"{m}_{h}"], 2) for h in HORIZONS] for m in ("miou", "iou")}
    out["plan_l2_at_1s_2s_3s_avg"] = [round(plan[f"l2_at_{h}"], 2) for h in HORIZONS]
    return out


if __name__ == "__main__":
    main()
