"""The benchmarks' --tiny modes run and report numbers that make sense (speed itself is never asserted)."""

import argparse
import copy
import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import torch

from occworlds.metrics import SceneStatistics
from occworlds.models import build_model
from occworlds.train import load_recipe

ROOT = Path(__file__).resolve().parents[1]


def benchmark(name: str) -> ModuleType:
    """A script of benchmarks/ as a module, for its functions."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = sys.modules[name] = importlib.util.module_from_spec(spec)  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_inference_benchmark_tiny(tmp_path):
    out = tmp_path / "inference.json"
    # One preset: the GPU suite's test below measures cascadeocc-tiny through the same code.
    args = ["--tiny", "--presets", "occworld", "--repeats", "1", "--agreement-scenes", "1", "--json", str(out)]
    args += ["--precisions", "fp32", "bf16"]  # bf16 named: by default only where the machine has it natively
    run = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "inference.py"), *args],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert "| occworld-tiny | bf16 |" in run.stdout and "| occworld-tiny | fp32 |" in run.stdout
    report = json.loads(out.read_text())
    assert set(report["presets"]) == {"occworld-tiny"}
    for rows in report["presets"].values():
        assert [r["precision"] for r in rows] == ["fp32", "bf16"]
        flops = rows[0]["gflop"]
        assert 0 < flops["rollout"] < flops["rollout_uncached"]  # the cache saves work
        for r in rows:
            assert r["fps"] > 0 and r["peak_mb"] >= 0
            assert set(r["seconds"]) == {"encode", "rollout", "decode", "forecast", "rollout_uncached"}
        agree = rows[1]["agreement_with_fp32"]
        assert rows[0]["agreement_with_fp32"] is None and all(0 <= v <= 1 for v in agree.values())
    trained = report["trained_agreement"]["bf16"]
    assert trained["voxels_all"] > 0.9  # a trained model's decisive logits survive bf16


def test_step_breakdown_times_every_part_across_epochs():
    # 9 + 2 steps: two scenes give an epoch of 10 windows, so the steps go on into the next epoch.
    run = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "step_breakdown.py"), "--warmup", "9", "--steps", "2"],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    table = [line.strip("|").split("|")[:2] for line in run.stdout.splitlines() if line.startswith("| ")]
    ms = {part.strip(): float(value) for part, value in table[1:]}  # under the header
    assert {"forecaster forward", "token loss", "backward", "optimizer step", "step"} <= set(ms)
    assert ms["step"] > 0 and all(value >= 0 for part, value in ms.items() if part != "rest of the forward")


def test_attention_benchmark_tiny_reports_the_kernel_attention_takes():
    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "attention.py"),
            "--tiny",
            "--repeats",
            "1",
            "--precisions",
            "fp32",
            "bf16",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    rows = [line.split(" | ") for line in run.stdout.splitlines() if line.startswith("| ") and "---" not in line]
    taken = {(row[0].strip("| "), row[3]): row[-1].strip(" |") for row in rows[1:]}
    assert len(taken) == 14 and all(float(x) > 0 for row in rows[1:] for x in row[4:8])
    # Matmuls only in bf16 over small score matrices; a self-attention over 1,024 tokens takes the kernel.
    assert (
        taken["rollout, a step, level 0", "bf16"] == "matmul" and taken["rollout, a step, level 0", "fp32"] == "fused"
    )
    assert taken["pose over the scene, training", "bf16"] == "matmul"
    assert taken["self-attention over 32 x 32 tokens", "bf16"] == "fused"


def test_horizon_benchmark_tiny_grows_linearly_with_the_cache_and_faster_without(tmp_path):
    out = tmp_path / "horizons.json"
    args = ["--tiny", "--presets", "occworld", "--horizons", "2", "4", "6", "--repeats", "1", "--json", str(out)]
    script = ROOT / "benchmarks" / "horizons.py"
    run = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=300, check=False)
    assert run.returncode == 0, run.stderr
    assert "| occworld-tiny | 6 |" in run.stdout
    rows = json.loads(out.read_text())["rows"]
    cached, uncached = ([r[mode]["gflop"] for r in rows] for mode in ("cached", "uncached"))
    assert all(c < u for c, u in zip(cached[1:], uncached[1:]))
    # Each further step costs the same with the cache (one frame's pass). Without it, S steps pass
    # S * 5 + S (S - 1) / 2 frames: 2 more steps cost 15 passes after 2 steps, 19 after 4.
    assert cached[2] - cached[1] == pytest.approx(cached[1] - cached[0], rel=0.1)
    assert (uncached[2] - uncached[1]) / (uncached[1] - uncached[0]) == pytest.approx(19 / 15, rel=0.1)
    assert len({r["cache_mb_per_frame"] for r in rows}) == 1 and rows[0]["cache_mb_per_frame"] > 0


def test_gpu_suite_runs_on_cpu_at_tiny_size_and_writes_its_tables(tmp_path):
    args = ["--device", "cpu", "--tiny", "--no-compile", "--presets", "cascadeocc", "--precisions", "fp32"]
    # fp32 training rows: a bf16 step takes about 50 s on a CPU without bf16 matmuls, fp32 a few.
    args += ["--train-precision", "fp32", "--repeats", "1", "--train-steps", "1", "--out", str(tmp_path)]
    script = ROOT / "benchmarks" / "gpu.py"
    run = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600, check=False)
    assert run.returncode == 0, run.stderr
    report = json.loads((tmp_path / "gpu.json").read_text())
    result = report["forecasting"]["cascadeocc-tiny"]
    assert result["agreement"]["tokens_equal"] == 1.0 and result["agreement"]["max_pose_gap_m"] < 1e-4
    assert [r["precision"] for r in result["rows"]] == ["fp32"] and result["rows"][0]["fps"] > 0
    assert [r["checkpointing"] for r in report["training"]] == [False, True]
    assert all(r["seconds_per_step"] > 0 for r in report["training"])
    table = (tmp_path / "gpu.md").read_text()
    assert report["device"] in table and "| cascadeocc-tiny | fp32 | no |" in table


def test_reproduction_pipeline_at_toy_size(tmp_path):
    """Every stage of `make reproduce` (benchmark, both stages for every row and seed, evaluation,
    tables) at toy size, so that the recipes and the script never rot."""
    script = [sys.executable, str(ROOT / "benchmarks" / "reproduce.py"), "--smoke", "--seeds", "0", "1"]
    script += ["--families", "cascadeocc-residual", "latent-flow", "--family-seeds", "1", "--out", str(tmp_path)]
    run = subprocess.run(script, capture_output=True, text=True, timeout=600, check=False)
    assert run.returncode == 0, run.stderr
    assert "[27/27] seed 1: latent-flow: timed" in run.stdout  # 2 jobs: the stages end in any order
    report = json.loads((tmp_path / "synthetic-v1.json").read_text())
    assert report["seeds"] == [0, 1] and report["family_seeds"] == [1] and report["commit"]
    recon = {k: len(v) for k, v in report["results"]["reconstruction"].items()}
    assert recon == {"vqvae": 2, "vqvae2": 2, "residual-vqvae": 1}
    rows = report["results"]["forecasting"]
    presets = ("occworld", "occworld-timemixer", "cascadeocc-plain", "cascadeocc")
    families = {"cascadeocc-residual": 1, "latent-flow": 1, "latent-flow (GT trajectory)": 1}
    assert {k: len(v) for k, v in rows.items()} == {
        **dict.fromkeys(presets, 2),
        "occworld (GT trajectory)": 2,
        **families,
    }
    assert rows["latent-flow (GT trajectory)"][0]["notes"]["trajectory"] == "ground_truth"
    assert report["parameters"]["cascadeocc-residual"] > 0 and report["parameters"]["latent-flow (GT trajectory)"] > 0
    assert all(r["memory_mb"] is not None and r["fps"] > 0 for v in rows.values() for r in v)
    references = report["results"]["reference"]
    assert {k: len(v) for k, v in references.items()} == {"copy-last": 1, "copy-warped": 1}  # one run for all seeds
    tables = (tmp_path / "synthetic-v1.md").read_text()
    for heading in ("## 3D occupancy reconstruction", "## 4D occupancy forecasting and planning", "## Ablation"):
        assert heading in tables
    assert "| x | x | cascadeocc |" in tables and "L2 averaged to t (m), ST-P3" in tables
    assert "## Families side by side" in tables and "| cascadeocc-residual | residual-vqvae | 1 |" in tables
    assert "| latent-flow (GT trajectory) | vqvae | 1 |" in tables
    ablation = tables.split("## Ablation")[1].split("## Families")[0]
    assert "| cascadeocc-residual |" not in ablation  # a family, not an ablation row
    for reference in ("copy-last", "copy-warped"):
        assert f"| {reference} |" in tables
        assert f"Each row against `{reference}`" in tables
    assert "| method | mIoU 1s | mIoU 2s | mIoU 3s | IoU 1s | IoU 2s | IoU 3s |" in tables  # per horizon

    finished = (tmp_path / "seed-0" / "cascadeocc" / "final" / "model.safetensors").stat().st_mtime_ns
    # Rerun one stage at a time (the serial path): every run is finished, so nothing trains again.
    rerun = subprocess.run([*script, "--jobs", "1"], capture_output=True, text=True, timeout=600, check=False)
    assert rerun.returncode == 0, rerun.stderr
    assert (tmp_path / "seed-0" / "cascadeocc" / "final" / "model.safetensors").stat().st_mtime_ns == finished
    assert (tmp_path / "synthetic-v1.md").read_text().split("\n", 3)[3] == tables.split("\n", 3)[3]  # same numbers


def test_reproduction_calls_a_difference_only_beyond_the_spread():
    """Rows saved without scene statistics: by whether their ranges over seeds overlap."""
    reproduce = benchmark("reproduce")
    assert reproduce.spread([1.0, 3.0, None]) == (2.0, 1.0, 3.0)

    def row(**cells):
        return reproduce.Summary({k: None if v is None else (v[0], v[0] - v[1], v[0] + v[1]) for k, v in cells.items()})

    a, b = row(miou_mean=(2.0, 0.5)), row(miou_mean=(1.0, 0.4))
    assert reproduce.verdict(a, b, "miou_mean", higher_is_better=True) == "better"
    assert reproduce.verdict(a, b, "miou_mean", higher_is_better=False) == "worse"
    assert reproduce.verdict(a, row(miou_mean=(1.0, 0.5)), "miou_mean", True) == "tie"  # ranges touch
    assert reproduce.cell(a, "miou_mean") == "2.00 ± 0.50"
    rows = {
        "a": row(miou_mean=(20.0, 0.1), iou_mean=(70.0, 1.0), l2_at_mean=(3.0, 0.1), collision_at_mean=None),
        "b": row(miou_mean=(21.0, 0.1), iou_mean=(70.5, 1.0), l2_at_mean=(2.0, 0.1), collision_at_mean=None),
    }
    assert reproduce.comparison(rows, "a")[-1] == "| b | better | tie | better | - |"


def test_reproduction_tables_pair_rows_over_scenes_and_cross_the_seeds():
    """Rows whose evaluations kept their scene statistics: intervals from the bootstrap over scenes and
    seeds, verdicts from the paired difference, even where the rows' own intervals overlap."""
    reproduce = benchmark("reproduce")
    rng = np.random.default_rng(0)
    truth = rng.uniform(10, 1000, (12, 6, 18, 1))  # 12 scenes whose sizes differ widely

    def evaluation(recall: float) -> dict:
        found = truth * recall * rng.uniform(0.98, 1.02, truth.shape)  # every scene about as well
        counts = np.concatenate([found, truth, found], -1)  # intersection = prediction: no false positive
        stats = SceneStatistics([f"s{i}" for i in range(12)], counts)
        return {"statistics": stats.to_dict(), "reconstruction": None, "miou_mean": 100 * recall}

    def figures(report: dict) -> dict:
        return {"miou_mean": report["miou_mean"]}

    better = reproduce.summarize([evaluation(0.62), evaluation(0.63)], figures)  # two seeds
    worse = reproduce.summarize([evaluation(0.60), evaluation(0.61)], figures)
    mean, low, high = better.cells["miou_mean"]
    assert low < mean < high and "(" in reproduce.cell(better, "miou_mean")
    assert reproduce.verdict(better, worse, "miou_mean", True) == "better"
    assert reproduce.verdict(better, better, "miou_mean", True) == "tie"
    assert "paired difference" in reproduce.comparison({"a": worse, "b": better}, "a")[1]


def test_reproduction_starts_each_row_after_its_tokenizer_and_the_paper_before_the_families():
    reproduce = benchmark("reproduce")
    args = argparse.Namespace(seeds=[0, 1], families=["cascadeocc-residual", "latent-flow"], family_seeds=[1])
    stages = [str(stage) for stage in reproduce.planned_stages(args)]
    assert stages[:3] == ["seed 0: tokenizer vqvae", "seed 0: occworld", "seed 0: occworld-timemixer"]
    assert len(stages) == len(set(stages)) == 2 * 6 + 3  # latent-flow reuses seed 1's vqvae
    families = stages.index("seed 1: tokenizer residual-vqvae")
    assert stages[families:] == [
        "seed 1: tokenizer residual-vqvae",
        "seed 1: cascadeocc-residual",
        "seed 1: latent-flow",
    ]
    for stage in reproduce.planned_stages(args):
        if stage.needs is not None:
            assert stages.index(str(stage.needs)) < stages.index(str(stage))


def test_reproduction_keeps_the_rows_of_an_earlier_run():
    """`--keep`: a families-only run adds its rows to the committed tables, which keep their own rows,
    order and provenance; an earlier run on another protocol is refused."""
    reproduce = benchmark("reproduce")
    earlier = json.loads((ROOT / "docs" / "reproduction" / "synthetic-v1.json").read_text())
    earlier.pop("kept", None)  # the committed tables, as one run that made all of their rows but the new one
    results = earlier["results"]
    results["forecasting"].pop("cascadeocc-residual", None)
    new_row = copy.deepcopy(results["forecasting"]["occworld"][:2])
    report = {
        **earlier,
        "seeds": [],
        "family_seeds": [0, 1],
        "command": "python benchmarks/reproduce.py --seeds --families cascadeocc-residual",
        "commit": "abc",
        "parameters": {"cascadeocc-residual": 1_000_000},
        "results": {
            "reconstruction": {"residual-vqvae": results["reconstruction"]["vqvae"][:2]},
            "forecasting": {"cascadeocc-residual": new_row},
            "reference": results["reference"],
        },
    }
    merged = reproduce.keep(report, earlier)
    assert list(merged["results"]["forecasting"]) == [*results["forecasting"], "cascadeocc-residual"]
    assert merged["seeds"] == earlier["seeds"] and merged["commit"] == "abc"
    (kept,) = merged["kept"]
    assert "occworld" in kept["rows"] and "copy-last" not in kept["rows"]  # ours replace theirs
    assert kept["commit"] == earlier["commit"]
    tables = reproduce.tables(merged)
    assert f"Rows kept from an earlier run (`{earlier['command']}`, commit {earlier['commit']})" in tables
    assert "| cascadeocc-residual | residual-vqvae | 2 |" in tables and "| x | x | cascadeocc |" in tables
    # Kept again by a later run, each row keeps the run that made it.
    later = reproduce.keep({**report, "commit": "def", "results": {"reference": results["reference"]}}, merged)
    assert [(g["commit"], "cascadeocc-residual" in g["rows"], "occworld" in g["rows"]) for g in later["kept"]] == [
        ("abc", True, False),
        (earlier["commit"], False, True),
    ]

    # A row made here on some seeds (a family's run remakes vqvae on seeds 0 and 1) keeps the earlier's others.
    earlier_vqvae = results["reconstruction"]["vqvae"]
    remade = [dict(e, seed=seed, name="remade") for e, seed in zip(earlier_vqvae[:2], (0, 1))]
    mixed = reproduce.keep({**report, "results": {**report["results"], "reconstruction": {"vqvae": remade}}}, earlier)
    assert len(earlier_vqvae) == 3 and "vqvae" in mixed["kept"][0]["rows"]
    assert [e["name"] for e in mixed["results"]["reconstruction"]["vqvae"]] == ["remade", "remade", "vqvae"]

    new_row[0]["notes"]["windows"] = 7  # evaluated on other windows: not comparable
    with pytest.raises(ValueError, match="another protocol"):
        reproduce.keep(report, earlier)
    with pytest.raises(ValueError, match="this run is on"):
        reproduce.keep({**report, "benchmark": "synthetic-v2"}, earlier)


def test_warp_ceiling_takes_the_warp_apart(tmp_path):
    from occworlds.data import SynthConfig, synthesize

    config = SynthConfig(grid_size=(64, 64, 8), frames=12)  # one window of 11 and its next frame
    synthesize(tmp_path / "val", 1, config=config, first_scene=100, progress=False)
    script = ROOT / "benchmarks" / "warp_ceiling.py"
    model = "cascadeocc-tiny.synthetic"
    args = ["--data", str(tmp_path / "val"), "--tokenizer", model, "--model", model]
    run = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=300, check=False)
    assert run.returncode == 0, run.stderr
    rows = [line for line in run.stdout.splitlines() if line.startswith("| ") and "/" in line and "mIoU" not in line]
    assert len(rows) == 14 and rows[0].startswith("| copy-warped")
    assert rows[-1].startswith(f"| {model}: voxel shift by its own planned trajectory |")
    scores = {}
    for row in rows:
        values = [float(v) for cell in row.split("|")[2:4] for v in cell.split("/")]
        assert len(values) == 6 and all(0 <= v <= 100 for v in values)
        scores[row.split("|")[1].strip()] = values
    # Moving the agents along their true futures is an oracle on them: it scores above the warp alone.
    warp = rows[0].split("|")[1].strip()
    assert scores["copy-warped, the agents moved along their true futures"][0] > scores[warp][0]


def test_ego_events_tell_stops_and_starts_from_the_steps():
    event = benchmark("ego_events").event
    moving, standing = [0.0, 2.0], [0.0, 0.05]  # a step out of each frame, metres per 0.5 s
    assert event({"rel_poses": torch.tensor([moving] * 11)}) == "neither"
    assert event({"rel_poses": torch.tensor([moving] * 7 + [standing] * 4)}) == "stops"
    assert event({"rel_poses": torch.tensor([standing] * 8 + [moving] * 3)}) == "starts"
    assert event({"rel_poses": torch.tensor([moving] * 4 + [standing] * 7)}) == "neither"  # stopped already


def test_the_moving_world_reads_the_reproductions_own_evaluations_and_files_the_rest_apart():
    reproduce = benchmark("reproduce")
    moving = benchmark("moving_world")
    out = Path("runs")
    occworld, cascadeocc = reproduce.Stage(0, "occworld", "vqvae"), reproduce.Stage(0, "cascadeocc", "vqvae2")
    path = {}
    for stage in (occworld, cascadeocc):
        for setting in moving.SETTINGS:
            for variant in (None, *moving.VARIANTS):
                path[stage.name, setting, variant] = moving.RowEvaluation(stage, setting, variant).path(out).name
    assert path["occworld", "planned", None] == path["cascadeocc", "planned", None] == "eval.json"
    assert path["occworld", "ground_truth_trajectory", None] == "eval-gt-trajectory.json"  # reproduce makes it
    assert path["cascadeocc", "ground_truth_trajectory", None] == "eval-moving-ground_truth_trajectory.json"
    assert path["cascadeocc", "planned", "copy-agents"] == "eval-moving-planned-copy-agents.json"
    assert len({(key[0], file) for key, file in path.items()}) == len(path)  # no two of a row share a file
    assert moving.RowEvaluation(cascadeocc, "planned", "ego-origin").name == "cascadeocc + ego-origin"


def test_the_moving_world_tables_read_each_setting_and_say_the_targets():
    benchmark("reproduce")  # moving_world builds on it
    moving = benchmark("moving_world")
    report = {"forecasting": {"miou": [50.0] * 6, "iou": [70.0] * 6, "movable_miou": [10.0, float("nan")] + [5.0] * 4}}
    steps = moving.per_step(report)
    assert steps["movable_miou"][:2] == [10.0, None] and steps["iou"] == [70.0] * 6  # NaN (no movable voxel) -> null
    rows = [{"seed": s, **steps} for s in (0, 1)]
    result = {"benchmark": "b", "command": "c", "commit": "x"}
    result["targets"] = {key: {"row": {"1s": True, "2s": False, "3s": False}} for key in moving.SETTINGS}
    for key in moving.SETTINGS:
        result[key] = {"references": {"past-motion": steps}, "rows": {"row": rows}}
    text = moving.table(result)
    assert text.count("| row (2 seeds) | 50.00 ± 0.00 / 50.00 ± 0.00 / 50.00 ± 0.00 |") == 2
    assert "- row above warp+agents-cv beyond the interval, every seed: 1s met, 2s not met, 3s not met." in text


def test_a_later_seed_or_a_levers_rows_join_the_moving_world_table():
    benchmark("reproduce")
    moving = benchmark("moving_world")
    steps = {"miou": [50.0] * 6, "iou": [70.0] * 6, "movable_miou": [10.0] * 6}

    def table_of(seeds: list[int], verdict: bool, commit: str, rows: tuple[str, ...] = ("row",)) -> dict:
        result = {"benchmark": "b", "command": f"run {seeds}", "commit": commit}
        result["targets"] = {
            key: {r: {"1s": verdict, "2s": True, "3s": False} for r in rows} for key in moving.SETTINGS
        }
        for key in moving.SETTINGS:
            result[key] = {
                "references": {"past-motion": steps},
                "rows": {r: [{"seed": s, **steps} for s in seeds] for r in rows},
            }
        return result

    # a later seed: each row's seeds join, and every verdict needs both tables'
    merged = moving.merged(table_of([2], True, "new"), table_of([0, 1], False, "old"))
    for key in moving.SETTINGS:
        assert [s["seed"] for s in merged[key]["rows"]["row"]] == [0, 1, 2]
        assert merged["targets"][key]["row"] == {"1s": False, "2s": True, "3s": False}
    assert merged["sources"] == [
        {"command": "run [0, 1]", "commit": "old", "seeds": [0, 1], "rows": ["row"]},
        {"command": "run [2]", "commit": "new", "seeds": [2], "rows": ["row"]},
    ]
    assert "`run [2]` at new (seed 2)" in moving.table(merged)
    other = table_of([0, 2], True, "old")
    other["planned"]["references"] = {"past-motion": {**steps, "miou": [1.0] * 6}}
    with pytest.raises(SystemExit, match=r"other planned references.*seeds \[2\] evaluated again"):
        moving.merged(table_of([2], True, "new"), other)
    # a lever's rows, of the same seeds: they join as they are, beside the earlier rows
    lever = moving.merged(table_of([0, 1], True, "new", rows=("row+lever",)), table_of([0, 1], False, "old"))
    assert "`run [0, 1]` at new (seeds 0, 1; rows row+lever and their variants)" in moving.table(lever)
    for key in moving.SETTINGS:
        assert list(lever[key]["rows"]) == ["row", "row+lever"]
        assert lever["targets"][key]["row"]["1s"] is False and lever["targets"][key]["row+lever"]["1s"] is True
    with pytest.raises(SystemExit, match=r"some of the planned rows \(\['row'\]\), not all"):
        moving.merged(table_of([2], True, "new", rows=("row", "row+lever")), table_of([0, 1], False, "old"))


def test_a_lever_is_a_row_of_its_own_trained_with_one_change_and_evaluated_with_its_variants():
    reproduce = benchmark("reproduce")
    moving = benchmark("moving_world")
    plain, lever = (reproduce.Stage(0, name, "vqvae2") for name in ("cascadeocc", "cascadeocc+flow-head"))
    assert moving.row_variants(plain, list(moving.VARIANTS)) == ["ego-origin", "copy-agents", "copy-static"]
    assert moving.row_variants(lever, list(moving.VARIANTS)) == [
        "ego-origin",
        "copy-agents",
        "copy-static",
        "copy-flow",
    ]
    assert lever.folder == "seed-0/cascadeocc+flow-head"
    overrides = ["model.type=cascadeocc-tiny", *reproduce.LEVERS["flow-head"]]
    config = load_recipe(ROOT / "recipes" / "synthetic-v1" / "world-model.yaml", overrides)
    model = build_model(config.model)
    assert model.flow_head is not None and model.cfg.copy_prior  # the row's recipe, and the one change
    assert moving.VARIANTS["copy-flow"]["copy_agents"] == "flow"
    assert model.cfg.replace(**moving.VARIANTS["copy-flow"]).copy_agents == "flow"  # a setting it takes


def test_the_agent_forecast_lever_trains_the_forecaster_and_is_evaluated_moving_the_agents_along_it():
    reproduce = benchmark("reproduce")
    moving = benchmark("moving_world")
    lever = reproduce.Stage(0, "occworld-timemixer+agent-forecast", "vqvae")
    variants = ["ego-origin", "copy-agents", "copy-static", "copy-forecast", "copy-forecast-static"]
    assert moving.row_variants(lever, list(moving.VARIANTS)) == variants
    overrides = ["model.type=occworld-timemixer-tiny", *reproduce.LEVERS["agent-forecast"]]
    model = build_model(load_recipe(ROOT / "recipes" / "synthetic-v1" / "world-model.yaml", overrides).model)
    assert model.agent_forecaster is not None and model.cfg.voxel_copy
    assert model.cfg.replace(**moving.VARIANTS["copy-forecast"]).copy_agents == "forecast"


def _learned_part_benchmark(name: str, preset: str, tmp_path, capsys, monkeypatch, **part) -> tuple[str, list]:
    """Run ``benchmarks/NAME.py`` on an untrained `preset` with `part` on a small synthetic scene: its
    output, and the cells of its six per-step rows."""
    from occworlds.data import SynthConfig, synthesize

    data = tmp_path / "data"
    synthesize(data, 1, config=SynthConfig(grid_size=(32, 32, 4), frames=12), progress=False)
    torch.manual_seed(0)
    build_model(preset, tokenizer={"grid_size": [32, 32, 4]}, **part).save_pretrained(tmp_path / "model")
    monkeypatch.setattr(sys, "argv", [f"{name}.py", str(tmp_path / "model"), "--data", str(data)])
    benchmark("_learned_part")  # what the script imports, as its folder on the path gives it
    benchmark(name).main()
    out = capsys.readouterr().out
    rows = [line.strip(" |").split(" | ") for line in out.splitlines() if line[:3] in {f"| {s}" for s in "123456"}]
    assert len(rows) == 6
    assert sum(int(r[1]) for r in rows) > 0  # the scene's agents move
    return out, rows


def test_the_agent_forecaster_benchmark_reads_an_untrained_one_as_the_last_step(tmp_path, capsys, monkeypatch):
    out, rows = _learned_part_benchmark(
        "agent_forecaster", "occworld-tiny", tmp_path, capsys, monkeypatch, agent_forecaster=True
    )
    assert all(abs(float(r[2]) - float(r[3])) < 0.01 and abs(float(r[5]) - float(r[6])) < 0.01 for r in rows)
    copies = {line.split(" | ")[0][2:]: line.split(" | ")[1:] for line in out.splitlines() if line.startswith("| warp")}
    assert copies["warp+agents-forecast"] == copies["warp+agents-cv"]  # untrained: the same copy


def test_the_flow_benchmark_scores_a_flow_heads_flow_against_the_datas(tmp_path, capsys, monkeypatch):
    _, rows = _learned_part_benchmark("flow_head", "cascadeocc-tiny", tmp_path, capsys, monkeypatch, flow_head=True)
    assert all(float(r[2]) == float(r[3]) for r in rows)  # a new head says nothing moves: exactly that error
