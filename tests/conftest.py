"""Shared fixtures: an isolated registry, the ../shared folder, offline Hugging Face settings."""

from __future__ import annotations

import copy
import importlib.util
import os
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from occworlds import registry

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
# The llama forecaster's tests need the optional extra (pip install -e ".[llm]"; ".[dev]" has it).
needs_transformers = pytest.mark.skipif(
    importlib.util.find_spec("transformers") is None, reason='needs transformers: pip install "occworlds[llm]"'
)
# The latent forecaster's, the diffusion extra (pip install -e ".[diffusion]"; ".[dev]" has it).
needs_diffusers = pytest.mark.skipif(
    importlib.util.find_spec("diffusers") is None, reason='needs diffusers: pip install "occworlds[diffusion]"'
)


def pytest_configure(config: pytest.Config) -> None:
    # Tests never touch the network: huggingface_hub reads these at import time.
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")
    if getattr(config.option, "numprocesses", None):  # pytest-xdist's controller, before its workers start
        # Idle OpenMP threads sleep instead of spinning: the parity tests' two threads share the cores
        # with the other worker.
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    # Two threads at most, shared among pytest-xdist's workers, fewer where OMP_NUM_THREADS asks:
    # oversubscribed OpenMP threads spin-wait, and a suite beside a training run slowed both by 10x on
    # two cores. Two workers of one thread each get through the suite a quarter sooner than one of two.
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    limit = int(os.environ.get("OMP_NUM_THREADS", "2"))
    threads = max(1, min(2, limit, os.cpu_count() or 1) // workers)
    torch.set_num_threads(threads)
    if workers > 1:
        os.environ["OMP_NUM_THREADS"] = str(threads)  # and the scripts that the tests start


@pytest.fixture
def parity_threads():
    """Two threads, whatever the suite runs on, for the tests against the OccWorld parity fixture: torch's
    CPU GroupNorm sums its float32 statistics in an order set by the thread count, and on one thread the
    encoder's features drift from the fixture's by up to 1.1e-3, enough to flip a token whose two nearest
    codes lie 1.6e-5 apart (docs/tokenizers.md, "Parity")."""
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def fresh_registry(monkeypatch: pytest.MonkeyPatch):
    """Registrations and plugin state made in a test vanish after it. The installed plugins are loaded into
    the real registry first: a plugin imported under a fresh registry would otherwise stay imported while
    its registrations vanished, and be missing from every later test."""
    registry.load_plugins()
    monkeypatch.setattr(registry, "_entries", copy.copy({k: dict(v) for k, v in registry._entries.items()}))
    monkeypatch.setattr(registry, "_namespaces", None)  # read again from the metadata, a test's fakes included
    monkeypatch.setattr(registry, "_contested", {})
    monkeypatch.setattr(registry, "_failures", {})
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    return registry


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory):
    """Six synthetic scenes of 40 frames on a 100 x 100 x 8 grid (the CPU-sized layout), made once per session."""
    from occworlds.data import SynthConfig, synthesize

    folder = tmp_path_factory.mktemp("synth")
    return synthesize(folder, 6, seed=0, config=SynthConfig(grid_size=(100, 100, 8)), progress=False)


def shared_path(*parts: str) -> Path:
    """A path under ../shared, or a skip with the reason when that folder is absent."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{path} is absent: the shared fixtures live outside the repository (see docs/getting-started.md)")
    return path


def toy_scene(grid: tuple[int, int, int] = (32, 32, 4), frames: int = 1, seed: int = 0) -> torch.Tensor:
    """A small structured scene (T, X, Y, Z) of Occ3D class ids: road, sidewalk, terrain, buildings,
    vegetation, cars and pedestrians, with the cars moving one voxel per frame along x."""
    g = torch.Generator().manual_seed(seed)
    X, Y, Z = grid
    out = torch.full((frames, X, Y, Z), 17, dtype=torch.long)
    out[:, :, :, 0] = 14  # terrain
    road = slice(Y // 2 - Y // 8, Y // 2 + Y // 8)
    out[:, :, road, 0] = 11  # driveable surface
    out[:, :, Y // 2 + Y // 8 : Y // 2 + Y // 4, 0] = 13  # sidewalk
    bx = int(torch.randint(0, X // 2, (1,), generator=g))
    out[:, bx : bx + X // 4, Y - Y // 5 :, : Z - 1] = 15  # a building
    out[:, X - X // 5 :, : Y // 5, 1:] = 16  # vegetation
    out[:, :: max(X // 4, 1), Y // 2 + Y // 8, 1] = 1  # barriers along the kerb
    for f in range(frames):
        for k in range(2):
            cx = (int(torch.randint(0, X - 4, (1,), generator=g)) + f) % (X - 4)
            cy = Y // 2 - Y // 8 + 1 + k * (Y // 8)
            out[f, cx : cx + 4, cy : cy + 2, 1:3] = 4  # a car
        px = int(torch.randint(0, X, (1,), generator=g))
        out[f, px, Y // 2 + Y // 6, 1:3] = 7  # a pedestrian
    return out


def toy_window(
    grid: tuple[int, int, int] = (32, 32, 4), frames: int = 6, batch: int = 1, seed: int = 0, pose_dims: int = 2
):
    """occ (B, T, X, Y, Z), rel_poses (B, T, pose_dims) (with 3, a turn of about 0.1 rad) and one-hot
    commands (B, T, 3) of toy scenes."""
    g = torch.Generator().manual_seed(seed)
    occ = torch.stack([toy_scene(grid, frames, seed + b) for b in range(batch)])
    rel_poses = torch.randn(batch, frames, 2, generator=g) * 0.5 + torch.tensor([0.0, 3.0])
    if pose_dims == 3:
        rel_poses = torch.cat([rel_poses, torch.randn(batch, frames, 1, generator=g) * 0.1], -1)
    commands = torch.nn.functional.one_hot(torch.randint(0, 3, (batch, frames), generator=g), 3).float()
    return occ, rel_poses, commands


def checkpointing_check(module: torch.nn.Module, loss: Callable[[], torch.Tensor]) -> None:
    """Turning activation checkpointing on in `module` keeps every gradient of `loss()` bit for bit and
    keeps fewer activations for the backward pass (counted by a saved-tensors hook, in elements)."""
    from occworlds.layers import set_activation_checkpointing

    def backward() -> tuple[dict[str, torch.Tensor], int]:
        saved: list[int] = []
        module.zero_grad(set_to_none=True)
        with torch.autograd.graph.saved_tensors_hooks(lambda t: saved.append(t.numel()) or t, lambda t: t):
            value = loss()
        value.backward()
        return {n: p.grad.clone() for n, p in module.named_parameters() if p.grad is not None}, sum(saved)

    kept, kept_elements = backward()
    assert set_activation_checkpointing(module) > 0, "no checkpointable block"
    recomputed, recomputed_elements = backward()
    set_activation_checkpointing(module, False)
    assert kept and recomputed.keys() == kept.keys()
    for name, grad in kept.items():
        assert torch.equal(recomputed[name], grad), name
    assert recomputed_elements < 0.6 * kept_elements, (recomputed_elements, kept_elements)
