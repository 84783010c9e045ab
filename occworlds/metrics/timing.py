"""Wall-clock timing and peak memory that mean something: synchronized, warmed up, device named.

OccWorld's own timer (``TransVQVAE.forward_autoreg_with_pose``) calls ``time.time()`` without
synchronizing the GPU and leaves the decoder out of its per-frame time; these helpers do neither.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import platform
import resource
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

__all__ = ["ForecastTiming", "Timing", "device_name", "peak_memory_mb", "time_call", "time_forecast"]


@dataclass(frozen=True)
class Timing:
    """Wall-clock statistics of repeated runs of one function, in milliseconds."""

    median_ms: float
    min_ms: float
    repeats: int


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_call(
    fn: Callable[[], object], device: torch.device | str = "cpu", *, repeats: int = 5, warmup: int = 1
) -> Timing:
    """Median and best wall time of `fn()` in milliseconds, with the device synchronized around each call."""
    device = torch.device(device)
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append((time.perf_counter() - start) * 1e3)
    return Timing(statistics.median(times), min(times), repeats)


def _rss_status(field: str) -> float | None:
    status = Path("/proc/self/status")
    if not status.exists():
        return None
    for line in status.read_text().splitlines():
        if line.startswith(field + ":"):
            return float(line.split()[1]) / 1024  # kB -> MB
    return None


def _release_free_heap() -> None:
    """Return freed heap pages to the OS (glibc), so that reused memory counts as new in a peak."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)


def peak_memory_mb(fn: Callable[[], object], device: torch.device | str = "cpu") -> float:
    """Peak memory in MB that `fn()` adds on top of what was already in use.

    CUDA: peak allocated by PyTorch's caching allocator. CPU: the process's peak resident set size,
    reset before the call through ``/proc/self/clear_refs`` (Linux); elsewhere the lifetime peak.
    """
    device = torch.device(device)
    gc.collect()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)
        fn()
        torch.cuda.synchronize(device)
        return (torch.cuda.max_memory_allocated(device) - base) / 2**20
    _release_free_heap()
    clear = Path("/proc/self/clear_refs")
    base = _rss_status("VmRSS")
    if base is not None and clear.exists():
        clear.write_text("5")  # resets VmHWM, the peak RSS, to the current RSS
        fn()
        return _rss_status("VmHWM") - base
    fn()
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak_kb / 1024 - (base or 0.0)


def device_name(device: torch.device | str = "cpu") -> str:
    """The card's name, or the CPU's model and the thread count PyTorch uses."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    cpu = platform.processor() or platform.machine()
    info = Path("/proc/cpuinfo")
    if info.exists():
        for line in info.read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return f"{cpu}, {torch.get_num_threads()} threads"


@dataclass(frozen=True)
class ForecastTiming:
    """FPS as occworlds defines it: future frames forecast per second of wall time, everything included
    (tokenizing the history, the autoregressive rollout, decoding to voxels), device synchronized."""

    fps: float
    seconds_per_forecast: float
    batch: int
    steps: int
    device: str


def time_forecast(
    model: torch.nn.Module,
    occ: torch.Tensor,
    rel_poses: torch.Tensor,
    commands: torch.Tensor,
    steps: int = 6,
    *,
    repeats: int = 3,
    warmup: int = 1,
    **forecast_kwargs: object,
) -> ForecastTiming:
    """Time ``model.forecast`` on one batch (OccWorld's timer skips decoding and never synchronizes)."""
    device = occ.device
    with torch.no_grad():
        timing = time_call(
            lambda: model.forecast(occ, rel_poses, commands, steps, **forecast_kwargs),
            device,
            repeats=repeats,
            warmup=warmup,
        )
    seconds = timing.median_ms / 1e3
    return ForecastTiming(occ.shape[0] * steps / seconds, seconds, occ.shape[0], steps, device_name(device))
