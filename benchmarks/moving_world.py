"""World models that move the world: every row against the strongest copies, in both trajectory settings.

    python benchmarks/moving_world.py                          # the four paper rows, 3 seeds
    python benchmarks/moving_world.py --rows cascadeocc --seeds 0
    python benchmarks/moving_world.py --smoke --out /tmp/mw    # the whole pipeline at toy size
    python benchmarks/moving_world.py --variants               # the trained rows only, no forecast-time variant
    python benchmarks/moving_world.py --seeds 2 --merge docs/reproduction/moving-world.json  # a seed joins a table
    python benchmarks/moving_world.py --rows cascadeocc --levers flow-head --tables /tmp/levers  # a lever's rows
    python benchmarks/moving_world.py --rows occworld-timemixer --levers agent-forecast --merge TABLE.json  # + the rows

On ``synthetic-v1`` val, the rows are trained as ``benchmarks/reproduce.py`` trains them (the same
recipes, seeds and run folders, so runs made by either serve both; a rerun skips what has finished and
resumes what was interrupted), then each is evaluated in the **planned** setting (the model plans its
own trajectory) and the **ground-truth-trajectory** setting (it is fed the true future ego steps, as
DOME and COME report), with the movable classes scored apart. Beside them, the references of each
setting, named for what they know (docs/evaluation.md, "Reference rows"); the two the rows must beat
are ``past-motion`` (planned: the past only) and ``warp+agents-cv`` (ground truth: the true ego future,
the agents at constant velocity). Each trained row is also evaluated with the forecast-time options of
:data:`VARIANTS`, one added at a time, each a row of its own: ``ego-origin`` (the copied voxels moved
with the ego origin rather than the lidar, ``voxel_copy_origin="ego"``), then ``copy-agents`` (that, and
their agents moved at their last observed step, ``copy_agents="last_step"``), then ``copy-static`` (that,
and the changed tokens keeping the observed static world, ``voxel_copy_static``); on the rows of the
``flow-head`` lever ``copy-flow`` (copy-agents with the agents carried at the flow head's flow instead),
on those of the ``agent-forecast`` lever ``copy-forecast`` (along the agent forecaster's forecast) and
``copy-forecast-static`` (that, and the static world kept). A row's planned
evaluation, and occworld's ground-truth one, are the reproduction's own (``eval.json``,
``eval-gt-trajectory.json``); the rest of a row's evaluations in a setting share one rollout per window
(the variants change only the copy after it), a job per row and setting, ``--jobs`` at a time.

Writes ``moving-world.json`` (per setting: ``references`` as {name: {miou, iou, movable_miou: 6
values}} and ``rows`` as {name: [{seed, miou, iou, movable_miou}]}, steps 1 to 6) and
``moving-world.md``, whose target lines say, at 1 / 2 / 3 s, whether every seed of a row is above the
setting's target reference beyond the 95 % interval of their paired difference over scenes.

``--merge FILE`` joins an earlier ``moving-world.json`` (of the same benchmark and references): of the same
rows, the seeds this run does not evaluate, so that a seed trained later, or on another machine, joins a
table without its runs being redone (a row's verdict is then every seed's of both); of other rows
only, those rows, so that a lever's rows join the paper rows' table. The JSON's ``sources`` says which
command and commit made which seeds and rows.

``--levers NAME`` trains and evaluates, instead of the rows, each row with one change to its recipe
(``reproduce.LEVERS``: ``flow-head``, flow as a second target; ``agent-forecast``, the other agents
forecast from their boxes), as a row ``ROW+NAME`` of its own run
folder on the row's tokenizer of the same seed, to be read against the row as trained.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from reproduce import (
    GT_SUFFIX,
    LEVERS,
    ROOT,
    ROWS,
    Progress,
    Setting,
    Stage,
    _commit,
    _reference,
    evaluated,
    perform_all,
    prepare,
    saved_evaluation,
)

from occworlds import from_pretrained
from occworlds._io import json_text
from occworlds.evaluation import evaluate_forecast_copies
from occworlds.metrics import EvaluationReport

# Each setting's references, the one to beat last; the key is the JSON's, the value the evaluation's name.
SETTINGS = {
    "planned": ("planned", ("copy-last", "copy-warped", "past-motion")),
    "ground_truth_trajectory": ("ground_truth", ("copy-last", "copy-warped", "warp+agents-cv")),
}
# Forecast-time options, each evaluated on every trained row as a row of its own (they change only the
# occupancy, so the trained models serve: models.config), one change at a time: name -> the config it overrides.
VARIANTS = {
    "ego-origin": {"voxel_copy_origin": "ego"},  # the copied voxels move with the ego origin, not the lidar
    "copy-agents": {"voxel_copy_origin": "ego", "copy_agents": "last_step"},  # ... and their agents move
    "copy-static": {"voxel_copy_origin": "ego", "copy_agents": "last_step", "voxel_copy_static": True},  # ... and
    # the changed tokens keep the observed static world
    "copy-flow": {"voxel_copy_origin": "ego", "copy_agents": "flow"},  # copy-agents at the flow head's flow, no boxes
    "copy-forecast": {"voxel_copy_origin": "ego", "copy_agents": "forecast"},  # ... along the agent forecaster's
    "copy-forecast-static": {"voxel_copy_origin": "ego", "copy_agents": "forecast", "voxel_copy_static": True},
}
# Variants that read what a lever trains (the flow head's flow, the agent forecaster): on that lever's rows only.
LEVER_VARIANTS = {"copy-flow": "flow-head", "copy-forecast": "agent-forecast", "copy-forecast-static": "agent-forecast"}
PER_STEP = ("miou", "iou", "movable_miou")
SECONDS = ("1s", "2s", "3s")


@dataclass(frozen=True)
class RowEvaluation:
    """A trained row evaluated in one setting (a key of SETTINGS), as trained or with a forecast-time
    variant. Plain data, so that the worker processes of ``--jobs`` receive it."""

    stage: Stage
    setting: str
    variant: str | None = None

    @property
    def name(self) -> str:
        return self.stage.name if self.variant is None else f"{self.stage.name} + {self.variant}"

    def path(self, out: Path) -> Path:
        folder = out / self.stage.folder
        # The reproduction's own evaluations of a row as trained, on the same protocol, where it makes them.
        made = {"planned": self.stage.name, "ground_truth_trajectory": self.stage.name + GT_SUFFIX}[self.setting]
        files = self.stage.evaluations()
        if self.variant is None and made in files:
            return folder / files[made]
        return folder / f"eval-moving-{self.setting}{'' if self.variant is None else '-' + self.variant}.json"

    def __str__(self) -> str:
        return f"{self.stage}{'' if self.variant is None else ' + ' + self.variant}: evaluated, {self.setting}"


def evaluate_row(tasks: tuple[RowEvaluation, ...], setting: Setting) -> list[dict]:
    """The evaluations of one trained row in one setting, as trained and with its variants: those saved,
    and the rest from one rollout per window (the variants change only the copy after it:
    ``WorldModel.forecast_copies``). Under ``--jobs`` this runs in a worker process."""
    stage, key = tasks[0].stage, tasks[0].setting
    trajectory = SETTINGS[key][0]
    windows, protocol = setting.forecasting()
    protocol |= {"trajectory": trajectory}
    reports = {task: saved_evaluation(task.path(setting.out), protocol) for task in tasks}
    missing = [task for task, report in reports.items() if report is None]
    if missing:
        model = from_pretrained(setting.out / stage.folder / "final")
        copies = {task.name: VARIANTS.get(task.variant, {}) for task in missing}
        options = {"limit": setting.limit, "progress": False, "trajectory": trajectory}
        for task, report in zip(missing, evaluate_forecast_copies(model, windows, copies, **options), strict=True):
            report.save(task.path(setting.out))
            reports[task] = json.loads(task.path(setting.out).read_text())  # as saved, what a rerun reads
    return [reports[task] | {"seed": stage.seed} for task in tasks]


def evaluate_all(tasks: list[RowEvaluation], setting: Setting, jobs: int, progress: Progress) -> list[dict]:
    """Every task's report, in order: one job per trained row and setting, `jobs` at a time, each worker
    on its share of the threads (an evaluation is a rollout per window at batch size 1, too small to
    keep two threads busy)."""
    groups: dict[tuple[Stage, str], list[RowEvaluation]] = {}
    for task in tasks:
        groups.setdefault((task.stage, task.setting), []).append(task)
    jobs_of = [tuple(group) for group in groups.values()]
    reports: dict[RowEvaluation, dict] = {}
    if jobs == 1:
        for group in jobs_of:
            reports.update(zip(group, evaluate_row(group, setting), strict=True))
            for task in group:
                progress(str(task))
        return [reports[task] for task in tasks]
    threads = max(1, torch.get_num_threads() // jobs)
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(jobs, mp_context=spawn, initializer=torch.set_num_threads, initargs=(threads,)) as pool:
        futures = [pool.submit(evaluate_row, group, setting) for group in jobs_of]
        for group, future in zip(jobs_of, futures, strict=True):
            reports.update(zip(group, future.result(), strict=True))
            for task in group:
                progress(str(task))
    return [reports[task] for task in tasks]


def row_variants(stage: Stage, variants: list[str]) -> list[str]:
    """The `variants` a trained row is evaluated with: those of :data:`LEVER_VARIANTS` on their lever's rows only."""
    return [v for v in variants if LEVER_VARIANTS.get(v, stage.lever) == stage.lever]


def evaluations(args: argparse.Namespace) -> dict:
    """Train what is missing, evaluate what is not evaluated, and gather every report by setting."""
    _, setting = prepare(args)
    stages: list[Stage] = []
    for seed in args.seeds:
        for row in args.rows:
            trained = [f"{row}+{lever}" for lever in args.levers] or [row]
            for stage in (Stage(seed, ROWS[row][0]), *(Stage(seed, name, ROWS[row][0]) for name in trained)):
                stages += [stage] if stage not in stages else []
    tasks = [
        RowEvaluation(stage, key, variant)
        for stage in stages
        if stage.tokenizer
        for variant in (None, *row_variants(stage, args.variants))
        for key in SETTINGS
    ]  # fmt: skip
    # Each reference once: none reads the trajectory a setting feeds the models.
    names = list(dict.fromkeys(name for _, refs in SETTINGS.values() for name in refs))
    progress = Progress(len(stages) + len(names) + len(tasks))
    windows, protocol = setting.forecasting()
    out = Path(args.out) / "moving-world" / "references"
    references = {}
    for name in names:
        evaluate = partial(_reference, name, windows, setting.limit)
        references[name] = evaluated(out / f"{name}.json", evaluate, protocol)
        progress(f"the {name} reference")
    reports = {key: {"references": {n: references[n] for n in refs}, "rows": {}} for key, (_, refs) in SETTINGS.items()}
    perform_all(stages, setting, args.jobs, progress)
    for task, report in zip(tasks, evaluate_all(tasks, setting, args.jobs, progress)):
        reports[task.setting]["rows"].setdefault(task.name, []).append(report)
    return reports


def per_step(report: dict) -> dict[str, list[float | None]]:
    """The six per-step values of each metric; None where a step has no figure (no movable voxel)."""
    forecasting = report["forecasting"]
    return {k: [None if v is None or v != v else float(v) for v in forecasting.get(k, [])] for k in PER_STEP}


def targets(reports: dict) -> dict[str, dict[str, dict[str, bool]]]:
    """Per setting and row: at 1 / 2 / 3 s, whether every seed is above the setting's target reference on
    both mIoU (or mIoU over the present classes, where the table reads that) and IoU, beyond the interval."""
    met: dict[str, dict[str, dict[str, bool]]] = {}
    for key, (_, names) in SETTINGS.items():
        target = EvaluationReport.from_dict(reports[key]["references"][names[-1]])
        met[key] = {}
        for row, seeds in reports[key]["rows"].items():
            verdicts = dict.fromkeys(SECONDS, True)
            for seed in seeds:
                differences = {d.figure: d for d in EvaluationReport.from_dict(seed).differences(target)}
                for s in SECONDS:
                    pair = [d for name, d in differences.items() if name.endswith(f"_{s}")]
                    verdicts[s] &= bool(pair) and all(d.beyond and d.value > 0 for d in pair)
            met[key][row] = verdicts
    return met


def merged(result: dict, earlier: dict) -> dict:
    """`result` joined with `earlier` (an earlier run's JSON of the same benchmark and references). Of
    the same rows, its seeds: their per-step values join each row, and each verdict holds where it held
    in both (an "every seed" verdict over two disjoint sets of seeds is the conjunction of theirs); a
    seed this run evaluated again is refused (its verdicts would count that seed's earlier runs). Of
    other rows only (a lever's table beside the paper rows'), its rows and their verdicts, as they are.
    Rows that are partly the same are refused."""
    problems = []
    if earlier["benchmark"] != result["benchmark"]:
        problems.append(f"benchmark {earlier['benchmark']!r}, not {result['benchmark']!r}")
    shared = {key: set(earlier[key]["rows"]) & set(result[key]["rows"]) for key in SETTINGS}
    same_rows = all(set(earlier[key]["rows"]) == set(result[key]["rows"]) for key in SETTINGS)
    for key in SETTINGS:
        if earlier[key]["references"] != result[key]["references"]:
            problems.append(f"other {key} references (another split or version of the data)")
        if shared[key] and not same_rows:
            problems.append(f"some of the {key} rows ({sorted(shared[key])}), not all")
    both = set(_source(earlier)["seeds"]) & set(_source(result)["seeds"])
    if same_rows and both:
        problems.append(f"seeds {sorted(both)} evaluated again here")
    if problems:
        raise SystemExit(
            "--merge: the earlier table has " + "; ".join(problems) + ": merge a table of other seeds or other rows."
        )
    made = _source(earlier)["rows"]  # what an earlier table's sources made, where they do not say
    earlier_sources = [
        {**source, "rows": source.get("rows", made)} for source in earlier.get("sources", [_source(earlier)])
    ]
    sources = [*earlier_sources, *result.get("sources", [_source(result)])]
    out = {**result, "targets": {}, "sources": sources}
    for key in SETTINGS:
        if same_rows:
            rows = {
                name: sorted([*seeds, *earlier[key]["rows"][name]], key=lambda s: s["seed"])
                for name, seeds in result[key]["rows"].items()
            }
            targets = {
                name: {s: ok and earlier["targets"][key][name][s] for s, ok in verdicts.items()}
                for name, verdicts in result["targets"][key].items()
            }
        else:
            rows = {**earlier[key]["rows"], **result[key]["rows"]}
            targets = {**earlier["targets"][key], **result["targets"][key]}
        out[key] = {"references": result[key]["references"], "rows": rows}
        out["targets"][key] = targets
    return out


def _source(result: dict) -> dict:
    """What made a table's rows: its command, commit, the seeds and the names of its rows."""
    seeds = sorted({s["seed"] for key in SETTINGS for rows in result[key]["rows"].values() for s in rows})
    rows = sorted({name for key in SETTINGS for name in result[key]["rows"]})
    return {"command": result["command"], "commit": result["commit"], "seeds": seeds, "rows": rows}


def _mean_and_half_range(values: np.ndarray) -> str:
    """A cell over seeds: the mean, and the half range with two seeds or more; "-" with none."""
    if not len(values):
        return "-"
    return f"{values.mean():.2f}" + (f" ± {np.ptp(values) / 2:.2f}" if len(values) > 1 else "")


def table(result: dict) -> str:
    lines = [f"# World models that move the world ({result['benchmark']})", ""]
    every = _source(result)["rows"]
    for source in result.get("sources", [_source(result)]):
        seeds = ", ".join(map(str, source["seeds"]))
        trained = sorted({name.split(" + ")[0] for name in source.get("rows", every)})  # the rows less their variants
        rows = "" if source.get("rows", every) == every else f"; rows {', '.join(trained)} and their variants"
        made = f"seed{'s' * (len(source['seeds']) > 1)} {seeds}{rows}"
        lines += [f"`{source['command']}` at {source['commit']} ({made})", ""]
    for key, (_, names) in SETTINGS.items():
        lines += [
            f"## {key.replace('_', ' ')}",
            "",
            "| row | mIoU 1 / 2 / 3 s | IoU 1 / 2 / 3 s | movable mIoU 1 / 2 / 3 s |",
        ]
        lines.append("|---|---|---|---|")
        section = result[key]

        def cells(values: dict[str, list[list[float]]]) -> list[str]:
            out = []
            for metric in PER_STEP:
                runs = np.array(values[metric], dtype=np.float64)  # (seeds, 6); None (no figure) is NaN
                picked = [runs[~np.isnan(runs[:, i]), i] for i in (1, 3, 5) if runs.shape[1] > i]
                out.append(" / ".join(_mean_and_half_range(p) for p in picked))
            return out

        for name, scores in section["references"].items():
            lines.append(f"| {name} | " + " | ".join(cells({m: [scores[m]] for m in PER_STEP})) + " |")
        for name, seeds in section["rows"].items():
            lines.append(
                f"| {name} ({len(seeds)} seed{'' if len(seeds) == 1 else 's'}) | "
                + " | ".join(cells({m: [s[m] for s in seeds] for m in PER_STEP}))
                + " |"
            )
        lines.append("")
        for name, verdicts in result["targets"][key].items():
            said = ", ".join(f"{s} {'met' if ok else 'not met'}" for s, ok in verdicts.items())
            lines.append(f"- {name} above {names[-1]} beyond the interval, every seed: {said}.")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--benchmark", default="synthetic-v1")
    parser.add_argument("--rows", nargs="+", default=list(ROWS), choices=ROWS, help="the rows to train and evaluate")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=VARIANTS, help="rows of their own")
    parser.add_argument("--out", default="runs/synthetic-v1", help="the runs, shared with benchmarks/reproduce.py")
    parser.add_argument("--data", help="the benchmark's folder (default: data/NAME; with --smoke, OUT/data)")
    parser.add_argument("--tables", help="where the tables go (default: docs/reproduction; with --smoke, OUT)")
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time, each on its share of the threads")
    parser.add_argument("--device", default="cpu", help="where to train (evaluation runs on the CPU)")
    parser.add_argument("--smoke", action="store_true", help="toy size: 2 scenes, 2 steps per run, 2 windows")
    parser.add_argument("--levers", nargs="*", default=[], choices=LEVERS, help="rows with one change, instead")
    parser.add_argument(
        "--merge", type=Path, help="an earlier moving-world.json whose other seeds or rows join the table"
    )
    args = parser.parse_args()
    earlier = json.loads(args.merge.read_text()) if args.merge else None  # read before the tables are rewritten
    folder = Path(args.tables or (args.out if args.smoke else ROOT / "docs" / "reproduction"))
    commit = _commit(ignore=folder)
    reports = evaluations(args)
    result = {
        "benchmark": args.benchmark + (" (smoke size)" if args.smoke else ""),
        "command": " ".join(["python", "benchmarks/moving_world.py", *sys.argv[1:]]),
        "commit": commit,
        "torch": torch.__version__,
        "targets": targets(reports),
    }
    for key in SETTINGS:
        result[key] = {
            "references": {name: per_step(r) for name, r in reports[key]["references"].items()},
            "rows": {
                name: [{"seed": s["seed"], **per_step(s)} for s in seeds]
                for name, seeds in reports[key]["rows"].items()
            },
        }
    if earlier is not None:
        result = merged(result, earlier)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "moving-world.json").write_text(json_text(result))
    (folder / "moving-world.md").write_text(table(result))
    print(table(result))
    print(f"wrote {folder / 'moving-world'}.md and .json")


if __name__ == "__main__":
    main()
