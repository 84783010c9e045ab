"""What a model card says about results: each evaluation as a result of one task on one dataset, its
figures rounded and with their 95 % intervals, the rows it was read against, and the text every card
carries (limitations, citation). Plain data in, text out: the hub renders cards with it.

A card's facts are data (``card.json``: see :func:`occworlds.hub.save_pretrained`); ``results`` is a
list of what :meth:`occworlds.metrics.EvaluationReport.card_results` returns, which
:func:`occworlds.hub.model_card` renders as a table and as the Hub's ``model-index``.
"""

from __future__ import annotations

from typing import Any

from huggingface_hub import EvalResult

__all__ = ["CITATION", "TASKS", "eval_results", "limitations", "results_markdown"]

# task -> its name on the Hub, and the figures a card reports for it: (key, label, scale to the unit shown).
TASKS: dict[str, tuple[str, tuple[tuple[str, str, float], ...]]] = {
    "occupancy-forecasting": (
        "3D occupancy forecasting",
        tuple(
            (f"{metric}_{column}", f"{label} {'Avg.' if column == 'mean' else column} (%)", 1.0)
            for metric, label in (("miou", "mIoU"), ("miou_present", "mIoU, present classes"), ("iou", "IoU"))
            for column in ("1s", "2s", "3s", "mean")
        ),
    ),
    "motion-planning": (
        "Ego motion planning",
        tuple(
            (f"{metric}_{column}", f"{label} {'Avg.' if column == 'mean' else column}{unit}", scale)
            for metric, label, unit, scale in (
                ("l2_at", "L2", " (m)", 1.0),
                ("collision_at", "Collision", " (%)", 100.0),
            )
            for column in ("1s", "2s", "3s", "mean")
        ),
    ),
    "occupancy-reconstruction": (
        "3D occupancy reconstruction",
        (("iou", "IoU (%)", 1.0), ("miou", "mIoU (%)", 1.0), ("miou_present", "mIoU, present classes (%)", 1.0)),
    ),
}

CITATION = """\
```bibtex
@inproceedings{zheng2024occworld,
  title     = {OccWorld: Learning a 3D Occupancy World Model for Autonomous Driving},
  author    = {Zheng, Wenzhao and Chen, Weiliang and Huang, Yuanhui and Zhang, Borui and Duan, Yueqi and Lu, Jiwen},
  booktitle = {European Conference on Computer Vision (ECCV)},
  year      = {2024}
}
@misc{hwang_cascadeocc,
  title  = {CascadeOcc: Rethinking 3D Occupancy World Models with Cascaded VQ Representations},
  author = {Hwang, Kyumin and Choi, Wonhyeok and Kim, Jaeyeul and Park, Jihun and Park, Daehee and Im, Sunghoon}
}
@software{occworlds,
  title = {occworlds: 3D occupancy world models from interchangeable parts},
  url   = {https://github.com/occworlds/occworlds}
}
```"""


def limitations(trained_on: str, scale: str) -> list[str]:
    """What every card says of what its model has not shown."""
    return [
        f"Trained on {trained_on}, at {scale}; it has not been tested on other data, and on other data it "
        "should be evaluated before it is used (`occworlds eval`).",
        "A world model for research: it has not been validated for driving, and its plans must not steer a vehicle.",
        "The intervals are a bootstrap over the evaluation's scenes: they say how much the figures would "
        "move on other scenes like these, not on another dataset.",
    ]


def results_markdown(results: list[dict[str, Any]], model: str) -> str:
    """The card's results: a table per task and dataset, the model's figures, their intervals and the
    reference rows' figures side by side."""
    sections = []
    for result in results:
        title, metrics = TASKS[result["task"]]
        data = result["dataset"]
        heading = f"### {title} on {data['name']}" + (f" {data['split']}" if data.get("split") else "")
        if data.get("version"):
            heading += f" (version {data['version']})"
        when = result.get("measured_at")
        said = result.get("protocol", "")
        if when:
            said += f" Measured at training step {when['step']} (epoch {when['epoch']})."
        references = result.get("references", {})
        if references:
            said += f" Beside it, the reference rows on the same windows: {', '.join(references)}."
        head = ["metric", model, "95 % interval", *references]
        lines = [heading, "", said.strip(), "", _row(head), _row(["---", "---:", "---", *["---:"] * len(references)])]
        for key, label, _ in metrics:
            if key not in result["metrics"]:
                continue
            value = result["metrics"][key]
            span = value.get("interval")
            cells = [label, f"{value['value']:.2f}", "-" if span is None else f"{span[0]:.2f}–{span[1]:.2f}"]
            cells += [f"{r[key]['value']:.2f}" if key in r else "-" for r in references.values()]
            lines.append(_row(cells))
        sections.append("\n".join(lines))
    return "\n\n".join(sections)


def eval_results(results: list[dict[str, Any]]) -> list[EvalResult]:
    """The model's own figures (not the reference rows') as the Hub's ``model-index``, each under its task
    and its dataset's name, split and version."""
    out = []
    for result in results:
        title, metrics = TASKS[result["task"]]
        data = result["dataset"]
        for key, label, _ in metrics:
            if key in result["metrics"]:
                out.append(
                    EvalResult(
                        task_type=result["task"],
                        task_name=title,
                        dataset_type=data["name"],
                        dataset_name=data["name"],
                        dataset_split=data.get("split"),
                        dataset_revision=data.get("version"),
                        metric_type=key,
                        metric_name=label,
                        metric_value=result["metrics"][key]["value"],
                    )
                )
    return out


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"
