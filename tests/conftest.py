"""Shared fixtures: an isolated registry, the ../shared folder, offline Hugging Face settings."""

from __future__ import annotations

import copy
import os
from pathlib import Path

import pytest
import torch

from occworlds import registry

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def pytest_configure(config: pytest.Config) -> None:
    # Tests never touch the network: huggingface_hub reads these at import time.
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")
    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


@pytest.fixture
def fresh_registry(monkeypatch: pytest.MonkeyPatch):
    """Registrations and plugin state made in a test vanish after it."""
    monkeypatch.setattr(registry, "_entries", copy.copy({k: dict(v) for k, v in registry._entries.items()}))
    monkeypatch.setattr(registry, "_failures", {})
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    return registry


def shared_path(*parts: str) -> Path:
    """A path under ../shared, or a skip with the reason when that folder is absent."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{path} is absent: the shared fixtures live outside the repository (see tests/README.md)")
    return path
