"""The rollout cache, growing and static: the same rollout either way, and a compiled step that compiles once."""

from __future__ import annotations

import pytest
import torch
from conftest import toy_window
from torch._dynamo.utils import counters

import occworlds
from occworlds.errors import InputError
from occworlds.models import Rollout, world_model
from occworlds.rollout_cache import RolloutCache

SMALL = {"tokenizer": {"grid_size": [32, 32, 4]}}


def small(name: str) -> occworlds.models.WorldModel:
    return occworlds.build_model(f"{name}-tiny", **SMALL).eval()


def test_a_static_slot_writes_in_place_at_the_frames_position():
    cache = RolloutCache(max_frames=5)
    slot = cache.slot(torch.nn.Identity())
    first = slot.extend("keys", torch.ones(2, 3, 4), dim=1)  # (N, T, C): three frames
    cache.advance(3)
    whole = slot.extend("keys", torch.full((2, 1, 4), 2.0), dim=1)
    assert whole is first and whole.shape == (2, 5, 4)  # one buffer, allocated at its full length
    assert whole[:, :3].eq(1).all() and whole[:, 3].eq(2).all() and whole[:, 4].eq(0).all()
    assert isinstance(cache.position, torch.Tensor) and cache.position.item() == 3


def test_a_growing_slot_appends():
    cache = RolloutCache()
    slot = cache.slot(torch.nn.Identity())
    slot.extend("keys", torch.ones(2, 3, 4), dim=1)
    cache.advance(3)
    assert slot.extend("keys", torch.zeros(2, 1, 4), dim=1).shape == (2, 4, 4) and cache.position == 3


def test_a_static_cache_fed_past_its_length_says_so():
    cache = RolloutCache(max_frames=4)
    with pytest.raises(InputError, match="max_frames = 4 was fed 5 frames"):
        cache.advance(5)


@pytest.mark.parametrize("name", ["occworld-timemixer", "cascadeocc"])
def test_the_static_cache_gives_the_growing_caches_rollout(name, monkeypatch):
    torch.manual_seed(0)
    model = small(name).double()
    occ, poses, commands = toy_window(frames=10, batch=2)
    runs = {}
    for kind in ("static", "growing"):
        if kind == "growing":  # the same rollout, its cache growing by torch.cat
            monkeypatch.setattr(world_model, "RolloutCache", lambda *_, **__: RolloutCache())
        runs[kind] = model.forecast(occ[:, :4], poses[:, :4].double(), commands.double(), steps=6)
    static, growing = runs["static"], runs["growing"]
    assert all(torch.equal(a, b) for a, b in zip(static.tokens, growing.tokens))
    torch.testing.assert_close(static.trajectory, growing.trajectory, rtol=0, atol=1e-9)


def test_a_compiled_forecaster_compiles_the_rollouts_step_once():
    """A rollout of six steps compiles two graphs, the history's pass and the step (the growing cache
    compiled one per step), and another window's rollout compiles nothing more. Dynamo's graphs are
    counted with the eager backend, whose guards are inductor's (benchmarks/inference.py --compile
    counts inductor's)."""
    torch.manual_seed(0)
    model = small("cascadeocc")
    occ, poses, commands = toy_window(frames=22, batch=1)

    def rollout(start: int) -> Rollout:
        window = slice(start, start + 5)
        tokens = model.tokenizer.encode(occ[:, window])
        return model.rollout(tokens, poses[:, window], commands[:, window], commands[:, start + 5 : start + 11])

    with torch.no_grad():
        eager = rollout(11)
        torch._dynamo.reset()
        model.forecaster.compile(backend="eager")
        rollout(0)
        warm = counters["stats"]["unique_graphs"]
        compiled = rollout(11)
    assert warm == 2  # the history's pass and the step
    assert counters["stats"]["unique_graphs"] == warm
    assert all(torch.equal(a, b) for a, b in zip(compiled[0], eager[0]))
    torch.testing.assert_close(compiled[1], eager[1])
