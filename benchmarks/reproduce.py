"""The paper's three tables at CPU scale: reconstruction, forecasting with planning, and the ablation.

    make reproduce                                    # = python benchmarks/reproduce.py: 3 seeds, 2 runs at a time
    python benchmarks/reproduce.py --seeds 0          # one seed
    python benchmarks/reproduce.py --smoke --out /tmp/smoke   # the whole pipeline at toy size, ~1 min

On the ``synthetic-v1`` benchmark (generated into ``data/synthetic-v1`` when missing, checked
against its fingerprint otherwise), for each seed: train the two tokenizers (``vqvae``, ``vqvae2``,
recipe ``recipes/synthetic-v1/tokenizer.yaml``), evaluate their reconstruction on the validation
scenes, then train the four ablation rows on their tokenizer of the same seed (recipe
``recipes/synthetic-v1/world-model.yaml``) and evaluate forecasting, planning, FPS and memory; once,
the two reference rows on the same windows (:data:`~occworlds.evaluation.REFERENCES`: OccWorld's
Copy&Paste, and the last frame warped by the true ego motion). Each
finished run leaves ``final/`` and ``eval.json`` under ``--out`` and is skipped by a rerun, so an
interrupted reproduction continues where it stopped (training itself resumes from its checkpoints).
``--jobs`` runs (2 by default) train and evaluate side by side, each on its share of the threads and
without a progress bar (each run's ``metrics.jsonl`` has its steps); the FPS and memory of every row
are measured afterwards, one model at a time on every thread.

``--families`` adds rows of other families on the same protocol, each on its own tokenizer, trained
on ``--family-seeds`` (two by default, to keep the paper's tables within their budget), and a table of
every row side by side::

    python benchmarks/reproduce.py --families cascadeocc-residual   # + the residual tokenizer's row
    python benchmarks/reproduce.py --families occllama --device cuda  # + the OccLLaMA-style row (llm extra)

A family's runs can be added to tables made earlier (another machine, session or commit) without
retraining what they hold: ``--keep`` takes that reproduction's JSON, and the rows this run does not
make are carried over from it, named in the tables with their command and commit::

    python benchmarks/reproduce.py --seeds --families cascadeocc-residual --keep docs/reproduction/synthetic-v1.json

The tables (Markdown and JSON, with the command and the commit) go to ``--tables``: every cell is
the mean over seeds and its half range; two rows are called different on a metric only when their
intervals (mean +- half range) do not overlap, otherwise a tie.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch

from occworlds import from_pretrained
from occworlds._io import json_text
from occworlds.contract import OCC3D_CLASS_NAMES
from occworlds.data import OccupancyWindows, SyntheticBenchmark, get_benchmark
from occworlds.ego import ego_steps
from occworlds.evaluation import REFERENCES, evaluate_forecasting, evaluate_reconstruction, evaluate_references
from occworlds.metrics import Bootstrap, EvaluationReport, SceneStatistics, peak_memory_mb
from occworlds.metrics.intervals import percentile_interval
from occworlds.metrics.report import PLANNING_CONVENTIONS
from occworlds.models import build_model
from occworlds.train import Trainer, load_recipe

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes" / "synthetic-v1"
# The tokenizers, each as the -tiny preset it belongs to, and the ablation rows (CascadeOcc's
# "Ablation studies" table): preset -> (tokenizer, Cascade, TimeMixer).
TOKENIZERS = {
    "vqvae": "occworld-tiny",
    "vqvae2": "cascadeocc-tiny",
    "residual-vqvae": "cascadeocc-residual-tiny",
    "dynamic-static-vqvae": "cascadeocc-dynamic-static-tiny",
}
ROWS = {
    "occworld": ("vqvae", False, False),
    "occworld-timemixer": ("vqvae", False, True),
    "cascadeocc-plain": ("vqvae2", True, False),
    "cascadeocc": ("vqvae2", True, True),
}
# The other families (--families), outside the paper's tables: preset -> its tokenizer. The llama rows
# need the llm extra, and a GPU to train in the budget (occllama: 8.2 s a step on 2 CPU threads, 16x occworld).
FAMILIES = {
    "cascadeocc-residual": "residual-vqvae",
    "cascadeocc-dynamic-static": "dynamic-static-vqvae",
    "occllama": "vqvae",
    "occllm": "dynamic-static-vqvae",
    "latent-flow": "vqvae",
}
# What a family's row changes in the shared world-model recipe: the copy prior acts on token logits,
# which a latent forecaster does not produce.
FAMILY_OVERRIDES = {"latent-flow": ["model.copy_prior=false"]}
# Levers (benchmarks/moving_world.py --levers): one change to a row's recipe, trained as a row of its own
# named "ROW+LEVER" on the row's tokenizer, so that the four paper rows stay as they are.
LEVERS = {
    "flow-head": ["model.flow_head=true"],  # flow as a second target (models.flow_head)
    "agent-forecast": ["model.agent_forecaster=true"],  # the other agents forecast (models.agent_forecaster)
}
# Rows also evaluated fed the true future ego steps (DOME's "GT trajectory" setting), as a row of its
# own: the latent row, whose peers report it, and occworld beside it to read it against.
GT_TRAJECTORY = ("occworld", "latent-flow")
GT_SUFFIX = " (GT trajectory)"
HORIZONS = ("1s", "2s", "3s", "mean")
# The notes that make two evaluations comparable (see `evaluated`).
PROTOCOL = ("frames", "windows", "planning_target", "occworld_windows")
SMOKE = {"train_scenes": 2, "val_scenes": 1, "frames": 16}  # benchmark size of --smoke
SPEED_WINDOWS = 12  # windows timed for FPS, alone on every thread
SMOKE_TRAINING = ["max_steps=2", "log_every=1", "checkpoint_every=2", "data.draws_per_scene=1", "batch_size=2"]


class Progress:
    """One line per stage of the reproduction: [k/N] what, and the time so far."""

    def __init__(self, total: int) -> None:
        self.total, self.done, self.started = total, 0, time.perf_counter()

    def __call__(self, what: str) -> None:
        self.done += 1
        minutes = (time.perf_counter() - self.started) / 60
        print(f"[{self.done}/{self.total}] {what}  ({minutes:.1f} min so far)", flush=True)


def train(recipe: str, out: Path, overrides: list[str], setting: Setting, tokenizer: Path | None = None) -> Path:
    """Train one run into `out` unless it has finished; resume it if it was interrupted."""
    final = out / "final"
    if not (final / "model.safetensors").is_file():
        config = load_recipe(RECIPES / recipe, overrides, out=str(out))
        trainer = Trainer(config, tokenizer=tokenizer, resume=True, device=setting.device, progress=setting.bars)
        if trainer.fit().stopped_early:
            print(f"stopped by a signal; {out} resumes from its checkpoint when this command runs again", flush=True)
            sys.exit(1)
    return final


def evaluated(path: Path, evaluate: Callable[[], EvaluationReport], protocol: dict) -> dict:
    """The saved evaluation at `path` if its notes match `protocol` (windows, planning target ...), else
    run `evaluate()` (an EvaluationReport) and save it: a code change that moves the protocol redoes
    the evaluations made before it, not the training."""
    saved = saved_evaluation(path, protocol)
    if saved is not None:
        return saved
    evaluate().save(path)
    return json.loads(path.read_text())


def saved_evaluation(path: Path, protocol: dict) -> dict | None:
    """The evaluation saved at `path` if there is one and its notes match `protocol`, else None."""
    if not path.is_file():
        return None
    saved = json.loads(path.read_text())
    changed = {k: saved["notes"].get(k) for k, v in protocol.items() if saved["notes"].get(k) != v}
    if changed:
        print(f"re-evaluating {path}: it was made with {changed}, the protocol is now {protocol}", flush=True)
        return None
    return saved


@dataclass(frozen=True)
class Setting:
    """What every stage reads: the runs' folder, the benchmark's, the shared training overrides. Plain
    data, so that the worker processes of ``--jobs`` receive it."""

    out: Path
    data: Path
    overrides: tuple[str, ...]
    limit: int | None  # windows (frames) evaluated: all, or a few at --smoke size
    device: str
    bars: bool  # progress bars while training: not with several runs at once, whose bars would overwrite each other

    def reconstruction(self) -> tuple[OccupancyWindows, dict]:
        """The validation frames and the notes that make two reconstruction evaluations comparable."""
        windows = OccupancyWindows(self.data / "val", 1, mode="sequential", next_frame=False)
        return windows, {"frames": len(windows) if self.limit is None else self.limit}

    def forecasting(self) -> tuple[OccupancyWindows, dict]:
        """OccWorld's windows of 5 observed + 6 forecast frames, and their notes."""
        windows = OccupancyWindows(self.data / "val", 11, mode="sequential")
        count = len(windows) if self.limit is None else self.limit
        return windows, {"windows": count, "planning_target": "occworld", "occworld_windows": False}


@dataclass(frozen=True)
class Stage:
    """One run: a tokenizer (`tokenizer` None) or a world-model row on the tokenizer of that name, of the
    same seed. Performing it trains the run unless it has finished and evaluates it unless evaluated."""

    seed: int
    name: str
    tokenizer: str | None = None

    @property
    def folder(self) -> str:
        return f"seed-{self.seed}/{self.name if self.tokenizer else 'tokenizer-' + self.name}"

    @property
    def needs(self) -> Stage | None:
        return Stage(self.seed, self.tokenizer) if self.tokenizer else None

    def evaluations(self) -> dict[str, str]:
        """Row name -> the file holding its evaluation."""
        if self.tokenizer is None:
            return {self.name: "eval.json"}
        gt = {self.name + GT_SUFFIX: "eval-gt-trajectory.json"} if self.name in GT_TRAJECTORY else {}
        return {self.name: "eval.json", **gt}

    @property
    def lever(self) -> str:
        """The lever of a row "ROW+LEVER" (a key of LEVERS); "" for a row as the recipe trains it."""
        return self.name.partition("+")[2]

    def __str__(self) -> str:
        return f"seed {self.seed}: {'tokenizer ' if self.tokenizer is None else ''}{self.name}"


def perform(stage: Stage, setting: Setting) -> None:
    """Train and evaluate `stage`; under ``--jobs`` this runs in a worker process."""
    out = setting.out / stage.folder
    if stage.tokenizer is None:
        overrides = [*setting.overrides, f"model.type={TOKENIZERS[stage.name]}", f"seed={stage.seed}"]
        tokenizer = from_pretrained(train("tokenizer.yaml", out, overrides, setting))
        windows, protocol = setting.reconstruction()
        evaluate = partial(
            evaluate_reconstruction, tokenizer, windows, limit=setting.limit, progress=False, name=stage.name
        )
        evaluated(out / "eval.json", evaluate, protocol)
        return
    row = stage.name.partition("+")[0]  # the paper row (or family) the lever changes
    overrides = [*setting.overrides, f"model.type={row}-tiny", f"seed={stage.seed}"]
    overrides += FAMILY_OVERRIDES.get(row, []) + LEVERS.get(stage.lever, [])
    tokenizer = setting.out / stage.needs.folder / "final"
    model = from_pretrained(train("world-model.yaml", out, overrides, setting, tokenizer=tokenizer))
    windows, protocol = setting.forecasting()
    for name, file in stage.evaluations().items():
        trajectory = "ground_truth" if name.endswith(GT_SUFFIX) else "planned"
        notes = protocol | ({"trajectory": trajectory} if trajectory == "ground_truth" else {})
        evaluate = partial(
            evaluate_forecasting, model, windows, limit=setting.limit, progress=False, name=name, trajectory=trajectory
        )
        evaluated(out / file, evaluate, notes)


def perform_all(stages: list[Stage], setting: Setting, jobs: int, progress: Progress) -> None:
    """Perform every stage, `jobs` at a time, each after the tokenizer it trains on.

    Two runs on one thread each get through about 27 % more steps per hour on 2 cores than one run on
    both (1.66 against 1.31 world-model steps a second, measured on the reproduction's machine): these
    models are too small to keep two threads busy. So ``--jobs`` splits the threads between the runs."""
    if jobs == 1:
        for stage in stages:
            perform(stage, setting)
            progress(f"{stage}: trained and evaluated")
        return
    threads = max(1, torch.get_num_threads() // jobs)
    waiting, running, done = list(stages), {}, set()

    def ready(stage: Stage) -> bool:
        return stage.needs is None or stage.needs in done

    spawn = multiprocessing.get_context("spawn")  # a fresh interpreter: no forked threads or torch state
    with ProcessPoolExecutor(jobs, mp_context=spawn, initializer=torch.set_num_threads, initargs=(threads,)) as pool:
        try:
            while waiting or running:
                # A free worker takes the first stage whose tokenizer is ready: rows before later seeds.
                while len(running) < jobs and (stage := next(filter(ready, waiting), None)):
                    waiting.remove(stage)
                    running[pool.submit(perform, stage, setting)] = stage
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in finished:
                    stage = running.pop(future)
                    if (error := future.exception()) is not None:  # an error, or a stop by a signal
                        print(f"{stage} did not finish; waiting for the stages still running", flush=True)
                        raise error
                    done.add(stage)
                    progress(f"{stage}: trained and evaluated")
        except KeyboardInterrupt:  # Ctrl-C reaches the workers too: their stages checkpoint and stop
            print("stopped by a signal; the reproduction resumes when this command runs again", flush=True)
            sys.exit(1)


def timed(model_folder: Path, windows: OccupancyWindows, limit: int | None) -> dict:
    """FPS over the first windows and the peak memory of one 5 -> 6 forecast, measured here, alone on
    every thread (not in a worker beside another run), and kept in ``speed.json`` beside the model."""
    path = model_folder.parent / "speed.json"
    threads = torch.get_num_threads()
    if path.is_file() and (saved := json.loads(path.read_text()))["threads"] == threads:
        return saved
    model = from_pretrained(model_folder)
    count = SPEED_WINDOWS if limit is None else limit
    fps = evaluate_forecasting(model, windows, limit=count, progress=False).fps
    sample = windows[0]
    occ, poses, commands = sample["occ"][None], ego_steps(sample, model.pose_dims)[None], sample["commands"][None]
    with torch.no_grad():
        memory = peak_memory_mb(lambda: model.forecast(occ[:, :5], poses[:, :5], commands, 6))
    speed = {"fps": fps, "memory_mb": memory, "threads": threads, "windows": count}
    path.write_text(json.dumps(speed, indent=2))
    return speed


def _reference(name: str, windows: OccupancyWindows, limit: int | None) -> EvaluationReport:
    (report,) = evaluate_references(windows, (name,), limit=limit, progress=False)
    return report


def prepare(args: argparse.Namespace) -> tuple[SyntheticBenchmark, Setting]:
    """The benchmark (generated into its folder when missing, checked against its fingerprint otherwise)
    and the setting every stage reads, from the command line of this script or of one that builds on it."""
    benchmark = get_benchmark(args.benchmark)
    if args.smoke:
        benchmark = benchmark.resized(**SMOKE)
    data = Path(args.data or (Path(args.out) / "data" if args.smoke else ROOT / "data" / benchmark.name))
    if (data / "benchmark.json").is_file():
        benchmark.check(data)
    else:
        print(f"generating {benchmark.name} into {data}", flush=True)
        benchmark.generate(data, overwrite=True, progress=not args.smoke)  # no manifest: nothing complete there
    train_root = data / "train"
    common = [f"data.root={train_root}", f"data.cache={train_root / '.cache'}", *(SMOKE_TRAINING if args.smoke else [])]
    return benchmark, Setting(
        Path(args.out), data, tuple(common), 2 if args.smoke else None, args.device, args.jobs == 1
    )


def run(args: argparse.Namespace) -> dict:
    commit = _commit(ignore=tables_folder(args))  # of the code that trains: taken before the hours of training
    benchmark, setting = prepare(args)
    stages = planned_stages(args)
    rows = [stage for stage in stages if stage.tokenizer]
    progress = Progress(len(REFERENCES) + len(stages) + len(rows))
    results: dict[str, dict[str, list[dict]]] = {"reconstruction": {}, "forecasting": {}, "reference": {}}
    # The reference rows, to read the models against: they learn nothing, so one run serves all seeds.
    forecast_windows, forecast_protocol = setting.forecasting()
    for name in REFERENCES:
        evaluate = partial(_reference, name, forecast_windows, setting.limit)
        results["reference"][name] = [evaluated(setting.out / name / "eval.json", evaluate, forecast_protocol)]
        progress(f"evaluated the {name} reference")
    perform_all(stages, setting, args.jobs, progress)
    for stage in stages:
        folder = setting.out / stage.folder
        speed = {}
        if stage.tokenizer:
            speed = timed(folder / "final", forecast_windows, setting.limit)
            progress(f"{stage}: timed")
        section = results["forecasting" if stage.tokenizer else "reconstruction"]
        for name, file in stage.evaluations().items():
            report = json.loads((folder / file).read_text())
            measured = {k: speed[k] for k in ("fps", "memory_mb") if k in speed}
            section.setdefault(name, []).append(report | measured | {"seed": stage.seed})
    return {
        "benchmark": benchmark.name if not args.smoke else f"{benchmark.name} (smoke size)",
        "seeds": args.seeds,
        "family_seeds": args.family_seeds if args.families else [],
        "parameters": {row: parameters(f"{row.removesuffix(GT_SUFFIX)}-tiny") for row in results["forecasting"]},
        "command": " ".join(["python", "benchmarks/reproduce.py", *sys.argv[1:]]),
        "commit": commit,
        "torch": torch.__version__,
        "results": results,
    }


def planned_stages(args: argparse.Namespace) -> list[Stage]:
    """Every run, in the order they start: the paper's rows seed by seed (``--seeds``), then the
    families' (``--family-seeds``), each row after its tokenizer."""
    paper = [(seed, row, tokenizer) for seed in args.seeds for row, (tokenizer, _, _) in ROWS.items()]
    families = [(seed, row, FAMILIES[row]) for seed in args.family_seeds for row in args.families]
    stages: list[Stage] = []
    for seed, row, tokenizer in paper + families:
        stages += [s for s in (Stage(seed, tokenizer), Stage(seed, row, tokenizer)) if s not in stages]
    return stages


def parameters(preset: str) -> int:
    """Parameters of a preset's whole model: tokenizer, forecaster and planner."""
    return sum(p.numel() for p in build_model(preset).parameters())


def tables_folder(args: argparse.Namespace) -> Path:
    return Path(args.tables or (args.out if args.smoke else ROOT / "docs" / "reproduction"))


def _commit(ignore: Path) -> str:
    """HEAD, and whether the checkout differs from it anywhere but in `ignore` (the tables being rewritten)."""
    status = ["git", "status", "--porcelain"]
    if ignore.resolve().is_relative_to(ROOT):
        status += ["--", ".", f":(exclude){ignore.resolve()}"]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
        dirty = subprocess.run(status, cwd=ROOT, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return head.stdout.strip() + (" (with uncommitted changes)" if dirty.stdout.strip() else "")


# ---- tables ----------------------------------------------------------------------------------
@dataclass
class Summary:
    """One row of the tables: each figure's mean over seeds with its 95 % interval (low, high), and the
    bootstrap's draws of each figure. A row saved before evaluations kept their scene statistics has no
    draws: its interval is then the mean +- half the range over seeds, and it says so."""

    cells: dict[str, tuple[float, float, float] | None]  # figure -> (mean, low, high)
    draws: dict[str, np.ndarray] | None = None
    scenes: list[str] | None = None


def spread(values: list[float | None]) -> tuple[float, float, float] | None:
    """Mean, and mean -+ half the range over seeds."""
    values = [v for v in values if v is not None]
    if not values:
        return None
    mean, half = statistics.fmean(values), (max(values) - min(values)) / 2
    return mean, mean - half, mean + half


def cell(summary: Summary, key: str, scale: float = 1.0) -> str:
    stat = summary.cells.get(key)
    if stat is None:
        return "-"
    mean, low, high = (v * scale for v in stat)
    if summary.draws is None or key not in summary.draws:
        return f"{mean:.2f} ± {(high - low) / 2:.2f}"
    return f"{mean:.2f} ({low:.2f}–{high:.2f})"


def forecast_metrics(report: dict) -> dict[str, float | None]:
    """The numbers of one forecasting report that the tables read, by column name."""
    f, p = report["forecasting"], report["planning"]
    values: dict[str, float | None] = {}
    for h in HORIZONS:
        values.update({f"{metric}_{h}": f.get(f"{metric}_{h}") for metric in ("miou", "iou")})
        values.update(
            {f"{key}_{h}": p.get(f"{key}_{h}") for key in ("l2_at", "l2_avg", "collision_at", "collision_avg")}
        )
    values["fps"], values["memory_mb"] = report["fps"], report["memory_mb"]
    return values


CLASSES = [n for i, n in enumerate(OCC3D_CLASS_NAMES) if i != 17]


def reconstruction_metrics(report: dict) -> dict[str, float]:
    rec = report["reconstruction"]
    return {"iou": rec["iou"][0], "miou": rec["miou"][0], **dict(zip(CLASSES, rec["per_class"][0]))}


def summarize(reports: list[dict], metrics: Callable[[dict], dict[str, float | None]]) -> Summary:
    """A row over its seeds: the bootstrap over scenes crossed with seeds where every seed's evaluation
    kept its scene statistics (docs/evaluation.md), else the half range over seeds."""
    per_seed = [metrics(r) for r in reports]
    cells = {key: spread([m[key] for m in per_seed]) for key in per_seed[0]}
    if not all(r.get("statistics") for r in reports):
        return Summary(cells)
    saved = [SceneStatistics.from_dict(r["statistics"]) for r in reports]
    figures = saved[0].figures(reconstruction=reports[0].get("reconstruction") is not None)
    draws = Bootstrap(len(saved[0].scenes)).draws([s.flat() for s in saved], figures)
    draws = {(CLASSES[int(k[6:])] if k.startswith("class_") else k): v for k, v in draws.items()}
    for key, values in draws.items():
        if cells.get(key) is not None:
            cells[key] = (cells[key][0], *percentile_interval(values))
    return Summary(cells, draws, saved[0].scenes)


def verdict(a: Summary, b: Summary, key: str, higher_is_better: bool) -> str:
    """Is row a better, worse or tied with row b on `key`: by the interval of their paired difference
    (the same scene draws) where both have draws, else by whether their intervals overlap."""
    if a.cells.get(key) is None or b.cells.get(key) is None:
        return "-"
    paired = a.draws is not None and b.draws is not None and a.scenes == b.scenes and key in a.draws and key in b.draws
    if paired:
        low, high = percentile_interval(a.draws[key] - b.draws[key])
        if low <= 0 <= high:
            return "tie"
        return "better" if (low > 0) == higher_is_better else "worse"
    (mean_a, low_a, high_a), (mean_b, low_b, high_b) = a.cells[key], b.cells[key]
    if low_a <= high_b and low_b <= high_a:
        return "tie"
    return "better" if (mean_a > mean_b) == higher_is_better else "worse"


AVERAGES = (("miou_mean", True), ("iou_mean", True), ("l2_at_mean", False), ("collision_at_mean", False))
HORIZON_COLUMNS = tuple((f"{m}_{h}", True) for m in ("miou", "iou") for h in HORIZONS[:3])


def comparison(
    rows: dict[str, Summary],
    base: str,
    keys: tuple[tuple[str, bool], ...] = AVERAGES,
) -> list[str]:
    """The table of every other row against `base`: better / worse / tie on `keys` (metric, higher is better)."""
    labels = {"miou": "mIoU", "iou": "IoU", "l2_at": "L2", "collision_at": "Col."}
    head = []
    for key, _ in keys:
        metric, horizon = key.rsplit("_", 1)
        head.append(f"{labels[metric]} {'Avg.' if horizon == 'mean' else horizon}")
    drawn = [s.draws is not None for s in rows.values()]
    if all(drawn):
        rule = "by the 95 % interval of the paired difference"
    elif any(drawn):
        rule = (
            "by the 95 % interval of the paired difference where both rows have scene statistics, "
            "else by overlapping ranges"
        )
    else:
        rule = "by whether the ranges over seeds overlap"
    lines = ["", f"Each row against `{base}` (better / worse / tie, {rule}):", ""]
    lines += ["| method | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
    for name, s in rows.items():
        if name != base:
            lines.append(f"| {name} | " + " | ".join(verdict(s, rows[base], k, up) for k, up in keys) + " |")
    return lines


def tables(report: dict) -> str:
    results = report["results"]
    lines = [
        f"# Reproduction on {report['benchmark']}",
        "",
        f"Command: `{report['command']}`; commit {report['commit']}; torch {report['torch']}; "
        f"seeds {', '.join(map(str, report['seeds'])) or 'none'}{families_seeds(report)}. {cells_line(results)}",
        *kept_lines(report),
        "",
        "## 3D occupancy reconstruction",
        "",
    ]
    recon = {name: summarize(reports, reconstruction_metrics) for name, reports in results["reconstruction"].items()}
    lines += ["| tokenizer | IoU | mIoU |", "|---|---:|---:|"]
    lines += [f"| {name} | {cell(s, 'iou')} | {cell(s, 'miou')} |" for name, s in recon.items()]
    lines += ["", "Per-class IoU (mean over seeds):", "", "| tokenizer | " + " | ".join(CLASSES) + " |"]
    lines += ["|---|" + "---:|" * len(CLASSES)]
    lines += [f"| {name} | " + " | ".join(f"{s.cells[c][0]:.1f}" for c in CLASSES) + " |" for name, s in recon.items()]

    rows = {name: summarize(reports, forecast_metrics) for name, reports in results["forecasting"].items()}
    # A reference computes nothing, so its speed and memory say nothing: no FPS or memory cells.
    reference = {name: summarize(reports, forecast_metrics) for name, reports in results.get("reference", {}).items()}
    for summary in reference.values():
        summary.cells.update(fps=None, memory_mb=None)
    everything = {**rows, **reference}
    notes = next(iter(results["forecasting"].values()))[0]["notes"] if results["forecasting"] else {}
    lines += ["", "## 4D occupancy forecasting and planning", ""]
    lines += [EvaluationReport(notes=notes).protocol() + " See docs/evaluation.md.", ""]
    head = ["mIoU 1s", "2s", "3s", "Avg.", "IoU 1s", "2s", "3s", "Avg.", "L2 1s", "2s", "3s", "Avg."]
    head += ["Col. 1s", "2s", "3s", "Avg.", "FPS", "Memory (MB)"]
    lines += ["| method | " + " | ".join(head) + " |", "|---|" + "---:|" * len(head)]
    for name, s in everything.items():
        cells = [cell(s, f"{m}_{h}") for m in ("miou", "iou", "l2_at") for h in HORIZONS]
        cells += [cell(s, f"collision_at_{h}", 100) for h in HORIZONS]
        cells += [cell(s, "fps"), cell(s, "memory_mb")]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Planning in both conventions:", ""]
    lines += ["| method | metric | 1s | 2s | 3s | Avg. |", "|---|---|---:|---:|---:|---:|"]
    for name, s in everything.items():
        for key, label, scale in PLANNING_CONVENTIONS:
            lines.append(f"| {name} | {label} | " + " | ".join(cell(s, f"{key}_{h}", scale) for h in HORIZONS) + " |")

    lines += ["", "## Ablation: Cascade x TimeMixer", ""]
    lines += ["| Cascade | TimeMixer | preset | mIoU Avg. | IoU Avg. | L2 Avg. | Col. Avg. | FPS |"]
    lines += ["|:---:|:---:|---|---:|---:|---:|---:|---:|"]
    for name, s in rows.items():
        if name not in ROWS:
            continue
        _, cascade, timemixer = ROWS[name]
        marks = ["x" if cascade else "", "x" if timemixer else ""]
        values = [cell(s, "miou_mean"), cell(s, "iou_mean"), cell(s, "l2_at_mean"), cell(s, "collision_at_mean", 100)]
        lines.append(f"| {marks[0]} | {marks[1]} | {name} | " + " | ".join([*values, cell(s, "fps")]) + " |")
    if any(name in FAMILIES for name in rows):
        lines += families_table(report, everything)
    if "occworld" in rows:
        lines += comparison(everything, "occworld")
    for base in reference:  # a model must beat each reference at every horizon
        lines += comparison({**rows, base: reference[base]}, base, HORIZON_COLUMNS)
    if "vqvae" in recon and "vqvae2" in recon:
        pairs = (("IoU", "iou"), ("mIoU", "miou"))
        said = ", ".join(f"{label} {verdict(recon['vqvae2'], recon['vqvae'], k, True)}" for label, k in pairs)
        lines += ["", f"Reconstruction, vqvae2 against vqvae: {said}."]
    return "\n".join(lines) + "\n"


def cells_line(results: dict[str, dict[str, list[dict]]]) -> str:
    """How the cells were made: the bootstrap where evaluations kept their scene statistics, else seeds' half range."""
    entries = [e for section in results.values() for reports in section.values() for e in reports]
    bootstrap = [bool(e.get("statistics")) for e in entries]
    crossed = (
        "mean over seeds (95 % interval: a bootstrap over the validation scenes crossed with the seeds, "
        "docs/evaluation.md); verdicts by the interval of each paired difference"
    )
    halves = "mean ± half range over seeds; verdicts by whether those ranges overlap"
    if all(bootstrap):
        return f"Cells: {crossed}."
    if not any(bootstrap):
        return (
            f"Cells: {halves} (these evaluations predate the scene statistics that scene-level intervals need: "
            "rerun the reproduction for them)."
        )
    return (
        f"Cells: where a cell shows an interval, {crossed}; where it shows ±, {halves} "
        "(evaluated before scene statistics)."
    )


def keep(report: dict, earlier: dict) -> dict:
    """`report` with the rows of `earlier` (a reproduction's JSON) that it does not make itself, for
    tables built over several runs; refuses an earlier run on another benchmark or protocol."""
    if earlier["benchmark"] != report["benchmark"]:
        raise ValueError(f"--keep holds {earlier['benchmark']!r} rows, this run is on {report['benchmark']!r}")
    merged: dict[str, dict[str, list[dict]]] = {}
    kept = []
    for section in {**earlier["results"], **report["results"]}:
        theirs, ours = earlier["results"].get(section, {}), report["results"].get(section, {})
        notes = next(iter(ours.values()), [{"notes": {}}])[0]["notes"]
        merged[section] = {}
        for name in {**theirs, **ours}:  # the earlier run's order, then the rows new here
            # Every run makes the references: ours replace theirs. A row made here on some seeds keeps the
            # earlier run's other seeds (a family's run remakes a shared tokenizer on the family seeds only).
            mine = seeded(ours.get(name, []), report)
            made = None if section == "reference" and mine else {seed for _, seed in mine}
            others = (
                [] if made is None else [pair for pair in seeded(theirs.get(name, []), earlier) if pair[1] not in made]
            )
            if others:
                saved = others[0][0]["notes"]
                differ = {k: (saved.get(k), notes[k]) for k in PROTOCOL if k in notes and saved.get(k) != notes[k]}
                if differ:
                    raise ValueError(f"--keep row {name!r} was evaluated under another protocol (kept, ours): {differ}")
                kept.append(name)
            by_seed = sorted(others + mine, key=lambda pair: -1 if pair[1] is None else pair[1])
            merged[section][name] = [entry if seed is None else {**entry, "seed": seed} for entry, seed in by_seed]
    # Each kept row keeps the provenance of the run that made it, which an earlier --keep may have recorded.
    groups = [{**g, "rows": [r for r in g["rows"] if r in kept]} for g in earlier.get("kept") or []]
    inherited = {r for g in groups for r in g["rows"]}
    own = {"rows": [r for r in kept if r not in inherited], "command": earlier["command"], "commit": earlier["commit"]}
    return {
        **report,
        "seeds": sorted({*earlier["seeds"], *report["seeds"]}),
        "family_seeds": sorted({*earlier.get("family_seeds", []), *report["family_seeds"]}),
        "parameters": {**earlier["parameters"], **report["parameters"]},
        "results": merged,
        "kept": [g for g in (own, *groups) if g["rows"]],
    }


def seeded(entries: list[dict], run: dict) -> list[tuple[dict, int | None]]:
    """A row's entries with their seeds: each entry's own or, in a JSON written before entries named
    theirs, the run's seeds in order (the paper's seeds, else the family seeds); None where neither fits."""
    if all("seed" in e for e in entries):
        return [(e, e["seed"]) for e in entries]
    for seeds in (run["seeds"], run.get("family_seeds", [])):
        if len(seeds) == len(entries):
            return list(zip(entries, seeds))
    return [(e, None) for e in entries]


def kept_lines(report: dict) -> list[str]:
    lines = []
    for group in report.get("kept", []):
        rows = ", ".join(f"`{name}`" for name in group["rows"])
        lines += ["", f"Rows kept from an earlier run (`{group['command']}`, commit {group['commit']}): {rows}."]
    return lines


def families_seeds(report: dict) -> str:
    seeds = report.get("family_seeds")
    return f" (other families: seeds {', '.join(map(str, seeds))})" if seeds else ""


def families_table(report: dict, rows: dict[str, Summary]) -> list[str]:
    """Every row side by side: forecasting per horizon, planning, speed, memory and size."""
    tokenizer = {**{row: t for row, (t, _, _) in ROWS.items()}, **FAMILIES}
    seeds = {name: len(reports) for name, reports in report["results"]["forecasting"].items()}
    head = ["mIoU 1s", "2s", "3s", "IoU 1s", "2s", "3s", "L2 Avg.", "FPS", "Memory (MB)", "Parameters (M)"]
    lines = ["", "## Families side by side", "", "| method | tokenizer | seeds | " + " | ".join(head) + " |"]
    lines += ["|---|---|---:|" + "---:|" * len(head)]
    for name, s in rows.items():
        cells = [cell(s, f"{m}_{h}") for m in ("miou", "iou") for h in HORIZONS[:3]]
        cells += [cell(s, "l2_at_mean"), cell(s, "fps"), cell(s, "memory_mb")]
        size = report["parameters"].get(name)
        cells.append("-" if size is None else f"{size / 1e6:.2f}")
        used = tokenizer.get(name.removesuffix(GT_SUFFIX), "-")
        lines.append(f"| {name} | {used} | {seeds.get(name, 1)} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--benchmark", default="synthetic-v1")
    parser.add_argument(
        "--seeds", type=int, nargs="*", default=[0, 1, 2], help="the paper's rows (none: families only)"
    )
    parser.add_argument("--families", nargs="*", default=[], choices=FAMILIES, help="rows of other families")
    parser.add_argument("--family-seeds", type=int, nargs="+", default=[0, 1], help="the seeds of --families")
    parser.add_argument("--out", default="runs/synthetic-v1", help="the runs (skipped by a rerun once finished)")
    parser.add_argument("--data", help="the benchmark's folder (default: data/NAME; with --smoke, OUT/data)")
    parser.add_argument("--tables", help="where the tables go (default: docs/reproduction; with --smoke, OUT)")
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time, each on its share of the threads")
    parser.add_argument("--device", default="cpu", help="where to train (evaluation runs on the CPU, as the tables)")
    parser.add_argument("--keep", help="an earlier reproduction's JSON whose rows this run does not make are kept")
    parser.add_argument("--smoke", action="store_true", help="toy size: 2 scenes, 2 steps per run, 2 windows")
    args = parser.parse_args()
    if args.jobs < 1:
        parser.error(f"--jobs is how many runs train at once, 1 or more; got {args.jobs}")
    report = run(args)
    if args.keep:
        report = keep(report, json.loads(Path(args.keep).read_text()))
    folder = tables_folder(args)
    folder.mkdir(parents=True, exist_ok=True)
    name = report["benchmark"].split()[0]
    (folder / f"{name}.json").write_text(json_text(report))
    (folder / f"{name}.md").write_text(tables(report))
    print(tables(report))
    print(f"wrote {folder / name}.md and .json")


if __name__ == "__main__":
    main()
