"""Forecasting speed and memory per preset: one 5 -> 6 forecast at batch 1, split into its stages.

    python benchmarks/inference.py                      # 200 x 200 x 16, the four presets, CPU: ~8 min
    python benchmarks/inference.py --tiny               # the -tiny presets on 64 x 64 x 8: seconds
    python benchmarks/inference.py --device cuda --precisions bf16 fp32
    python benchmarks/inference.py --presets occworld cascadeocc --json out/inference.json

For each preset (random weights: speed does not depend on them) and precision, on the frames of a
synthetic scene: parameters; FLOPs of each stage, counted by ``torch.utils.flop_counter``; the median
wall time of encoding the 5 observed frames, the cached rollout of 6 steps, decoding the 6 forecast
frames, and of the whole ``WorldModel.forecast`` (FPS = 6 / that time, see
``occworlds.metrics.timing``); the rollout without the cache, as OccWorld runs it (every step reruns
the transformer over all frames); peak memory of one forecast; and, for bf16, how many of its
predicted tokens and voxels equal fp32's. A matmul of 2048^3 measures the machine's peak, against
which each stage's FLOP rate is given. The bundled trained model (``cascadeocc-tiny.synthetic``)
gives the bf16 agreement of a trained model too, where logits are decisive rather than near ties.
``--compile [MODE]`` compiles the forecaster with ``torch.compile`` (``reduce-overhead``: with CUDA
graphs) and counts its graphs: one rollout warms it up (untimed) and should compile two, the
history's pass and the step, the rollout's cache being static (``occworlds.rollout_cache``); the
timed calls after it should compile nothing more.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections.abc import Callable
from functools import partial
from pathlib import Path

import torch
from torch._dynamo.utils import counters
from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count

from occworlds import from_pretrained
from occworlds.data import OccupancyWindows, SynthConfig, synthesize
from occworlds.ego import ego_steps
from occworlds.metrics import device_name, peak_memory_mb, time_call
from occworlds.models import Forecast, Rollout, WorldModel, build_model
from occworlds.precision import DTYPES, PRECISIONS, autocast, default_precisions

PRESETS = ("occworld", "occworld-timemixer", "cascadeocc-plain", "cascadeocc")
HISTORY, STEPS = 5, 6  # OccWorld's protocol: 2 s observed, 3 s forecast at 2 Hz
WINDOW_FIELDS = ("occ", "rel_poses", "rel_yaws", "commands")  # what a forecast reads of a window
TRAINED = "cascadeocc-tiny.synthetic"


def matmul_peak_gflops(device: torch.device, precision: str, size: int = 2048, repeats: int = 5) -> float:
    a, b = (torch.randn(size, size, device=device, dtype=DTYPES[precision]) for _ in range(2))
    timing = time_call(lambda: a @ b, device, repeats=repeats, warmup=2)
    return 2 * size**3 / (timing.min_ms / 1e3) / 1e9


def cpu_attention_flops(query: torch.Size, key: torch.Size, value: torch.Size, *_: object, **__: object) -> int:
    return sdpa_flop_count(query, key, value)


def gflops(fn: Callable[[], object]) -> float:
    # PyTorch's counter knows the CUDA attention kernels but not the CPU one that SDPA picks for batched
    # inputs (the tokenizers' attention at 50 x 50: 19 GFLOP per frame); count it with the same formula.
    cpu_attention = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu
    counter = FlopCounterMode(display=False, custom_mapping={cpu_attention: cpu_attention_flops})
    with counter:
        fn()
    return counter.get_total_flops() / 1e9


def scene_window(grid: tuple[int, int, int], tmp: Path, device: torch.device) -> dict[str, torch.Tensor]:
    """The first 11-frame window of a 12-frame synthetic scene at `grid` (a window needs its next frame)."""
    root = synthesize(tmp / f"scene-{'x'.join(map(str, grid))}", 1, config=SynthConfig(grid, frames=12), progress=False)
    sample = OccupancyWindows(root.root, HISTORY + STEPS, mode="sequential")[0]
    return {k: sample[k][None].to(device) for k in WINDOW_FIELDS}


class Forecasting:
    """One model, one window: the calls that the benchmark times, counts and compares."""

    def __init__(self, model: WorldModel, window: dict[str, torch.Tensor]) -> None:
        self.model = model
        self.occ, self.poses = window["occ"][:, :HISTORY], ego_steps(window, model.pose_dims)[:, :HISTORY]
        self.commands = window["commands"]
        self.history_commands, self.future = self.commands[:, :HISTORY], self.commands[:, HISTORY:]
        with torch.no_grad():
            self.tokens = model.tokenizer.encode(self.occ)
            self.predicted = self.rollout().tokens

    def encode(self) -> list[torch.Tensor]:
        return self.model.tokenizer.encode(self.occ)

    def rollout(self, use_cache: bool = True) -> Rollout:
        return self.model.rollout(self.tokens, self.poses, self.history_commands, self.future, use_cache=use_cache)

    def decode(self) -> torch.Tensor:
        return self.model.tokenizer.decode(self.predicted).argmax(-1)

    def forecast(self) -> Forecast:
        return self.model.forecast(self.occ, self.poses, self.commands, STEPS)


def compiled_graphs() -> int:
    """Graphs that dynamo has compiled in this process."""
    return counters["stats"]["unique_graphs"]


def warm_up(bench: Forecasting) -> int:
    """One rollout, which compiles the history's pass and the step: how many graphs it compiled."""
    before = compiled_graphs()
    bench.rollout()
    return compiled_graphs() - before


def agreement(result: Forecast, reference: Forecast) -> dict[str, float]:
    """Fractions of predicted tokens (finest scale: first step, all steps) and voxels equal to the reference's."""
    tokens, ref = result.tokens[-1], reference.tokens[-1]
    return {
        "tokens_step1": (tokens[:, 0] == ref[:, 0]).float().mean().item(),
        "tokens_all": (tokens == ref).float().mean().item(),
        "voxels_all": (result.occupancy == reference.occupancy).float().mean().item(),
    }


def measure(model: WorldModel, window: dict, device: torch.device, args: argparse.Namespace) -> list[dict]:
    """One row per precision (fp32 first, the reference of the others' agreement)."""
    rows, reference = [], None
    with torch.no_grad():
        bench = Forecasting(model, window)
        uncached = partial(bench.rollout, use_cache=False)
        flops = {
            "encode": gflops(bench.encode),
            "rollout": gflops(bench.rollout),
            "decode": gflops(bench.decode),
            "rollout_uncached": gflops(uncached),
        }
        if args.compile:  # after counting: the counter needs the eager ops
            model.forecaster.compile(mode=None if args.compile == "default" else args.compile)
        for precision in args.precisions:
            with autocast(device, precision):
                graphs = warm_up(bench) if args.compile else 0
                start = compiled_graphs()
                bench = Forecasting(model, window)  # the tokens that this precision encodes and predicts
                stages = {"encode": bench.encode, "rollout": bench.rollout, "decode": bench.decode}
                seconds = {s: time_call(fn, device, repeats=args.repeats).median_ms / 1e3 for s, fn in stages.items()}
                seconds["forecast"] = time_call(bench.forecast, device, repeats=args.repeats).median_ms / 1e3
                # before the rollout without the cache, whose every length is a new graph
                compiled = compiled_graphs() - start if args.compile else None
                if not args.skip_uncached:
                    uncached = partial(bench.rollout, use_cache=False)
                    seconds["rollout_uncached"] = time_call(uncached, device, repeats=1, warmup=0).median_ms / 1e3
                peak = peak_memory_mb(bench.forecast, device)
                result = bench.forecast()
            if precision == "fp32":
                reference = result
            rows.append(
                {
                    "precision": precision,
                    "seconds": seconds,
                    "fps": STEPS / seconds["forecast"],
                    "peak_mb": peak,
                    "graphs": None if compiled is None else {"warm_up": graphs, "after": compiled},
                    "agreement_with_fp32": None
                    if reference is None or precision == "fp32"
                    else agreement(result, reference),
                }
            )
    params = sum(p.numel() for p in model.parameters())
    return [{"params": params, "gflop": flops, **row} for row in rows]


def trained_agreement(tmp: Path, device: torch.device, precision: str, scenes: int = 4) -> dict[str, float]:
    """bf16 (or fp16) against fp32 for the bundled trained model, averaged over synthetic scenes."""
    model = from_pretrained(TRAINED).to(device).eval()
    grid = tuple(model.tokenizer.grid_size)
    frames = HISTORY + STEPS + 1  # one window and its next frame
    root = synthesize(tmp / "trained", scenes, config=SynthConfig(grid, frames=frames), progress=False).root
    windows = OccupancyWindows(root, HISTORY + STEPS, mode="sequential")
    totals: dict[str, float] = {}
    with torch.no_grad():
        for i in range(len(windows)):
            bench = Forecasting(model, {k: windows[i][k][None].to(device) for k in WINDOW_FIELDS})
            reference = bench.forecast()
            with autocast(device, precision):
                result = bench.forecast()
            for key, value in agreement(result, reference).items():
                totals[key] = totals.get(key, 0.0) + value / len(windows)
    return totals


def compile_note(mode: str | bool | None) -> str:
    # Reports from before the modes say False for eager.
    return f", the forecaster compiled by torch.compile ({mode})" if mode else ""


def percent(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def tables(report: dict) -> str:
    """The run's tables in Markdown (what it prints, and what docs/performance.md quotes from its JSON)."""
    peaks = report["matmul_peak_gflops"]
    lines = [
        f"Forecasting on {report['device']}, grid {report['grid']}, batch 1, {HISTORY} observed -> {STEPS} forecast "
        f"frames, torch {report['torch']}{compile_note(report['compile'])}; matmul peak "
        + ", ".join(f"{p} {g:.0f} GFLOP/s" for p, g in peaks.items()),
        "",
        "| preset | params | GFLOP encode / rollout / decode | rollout GFLOP without cache |",
        "|---|---:|---:|---:|",
    ]
    for name, rows in report["presets"].items():
        g = rows[0]["gflop"]
        lines.append(
            f"| {name} | {rows[0]['params']:,} | {g['encode']:.0f} / {g['rollout']:.0f} / {g['decode']:.0f} | "
            f"{g['rollout_uncached']:.0f} |"
        )
    lines += [
        "",
        "| preset | precision | encode s | rollout s | decode s | forecast s | FPS | peak MB | rollout s without cache "
        "| % of matmul peak (enc / roll / dec) | tokens = fp32 (step 1 / all) | voxels = fp32 |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, rows in report["presets"].items():
        for r in rows:
            s, g, peak = r["seconds"], r["gflop"], peaks[r["precision"]]
            use = " / ".join(f"{100 * g[k] / s[k] / peak:.0f}" for k in ("encode", "rollout", "decode"))
            agree = r["agreement_with_fp32"] or {}
            uncached = f"{s['rollout_uncached']:.2f}" if "rollout_uncached" in s else "-"
            lines.append(
                f"| {name} | {r['precision']} | {s['encode']:.2f} | {s['rollout']:.2f} | {s['decode']:.2f} | "
                f"{s['forecast']:.2f} | {r['fps']:.2f} | {r['peak_mb']:,.0f} | {uncached} | {use} | "
                f"{percent(agree.get('tokens_step1'))} / {percent(agree.get('tokens_all'))} | "
                f"{percent(agree.get('voxels_all'))} |"
            )
    if report["compile"]:
        lines += [
            "",
            "| preset | precision | graphs compiled by the warm-up rollout | recompiles after warm-up |",
            "|---|---|---:|---:|",
        ]
        lines += [
            f"| {name} | {r['precision']} | {r['graphs']['warm_up']} | {r['graphs']['after']} |"
            for name, rows in report["presets"].items()
            for r in rows
        ]
    for precision, agree in report["trained_agreement"].items():
        lines += [
            "",
            f"Trained {TRAINED}, {precision} vs fp32 over synthetic scenes: tokens equal "
            f"{percent(agree['tokens_step1'])} at step 1, {percent(agree['tokens_all'])} over all steps; voxels equal "
            f"{percent(agree['voxels_all'])}.",
        ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tiny", action="store_true", help="the -tiny presets on their 64 x 64 x 8 grid")
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    parser.add_argument(
        "--precisions", nargs="+", choices=PRECISIONS, help="default: fp32, and bf16 where the device has it natively"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per stage, after a warm-up call")
    parser.add_argument(
        "--compile", nargs="?", const="default", choices=("default", "reduce-overhead", "max-autotune"),
        help="torch.compile the forecaster in this mode (reduce-overhead: CUDA graphs)",
    )  # fmt: skip
    parser.add_argument("--skip-uncached", action="store_true", help="do not time the rollout without the cache")
    parser.add_argument("--agreement-scenes", type=int, default=4, help="scenes of the trained model's agreement")
    parser.add_argument("--json", help="also write the results to this file")
    args = parser.parse_args()
    device = torch.device(args.device)
    precisions = args.precisions or default_precisions(device)
    args.precisions = sorted(set(precisions), key=lambda p: p != "fp32")  # fp32 first: the reference
    presets = [f"{p}-tiny" if args.tiny else p for p in args.presets]
    report: dict = {"device": device_name(device), "torch": torch.__version__, "compile": args.compile, "presets": {}}
    size = 512 if args.tiny else 2048  # bf16 without AMX runs at a few GFLOP/s: 2048^3 takes seconds per call
    report["matmul_peak_gflops"] = {p: matmul_peak_gflops(device, p, size) for p in args.precisions}
    with tempfile.TemporaryDirectory(prefix="occworlds-bench-") as tmp:
        windows: dict[tuple, dict] = {}
        for name in presets:
            torch.manual_seed(0)
            model = build_model(name).to(device).eval()
            grid = tuple(model.tokenizer.grid_size)
            if grid not in windows:
                windows[grid] = scene_window(grid, Path(tmp), device)
            report["grid"] = "x".join(map(str, grid))
            report["presets"][name] = measure(model, windows[grid], device, args)
        others = [p for p in args.precisions if p != "fp32"]
        report["trained_agreement"] = {
            p: trained_agreement(Path(tmp), device, p, args.agreement_scenes) for p in others
        }
    print(tables(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
