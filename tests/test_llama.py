"""The OccLLaMA-style forecaster: its block-causal LLaMA backbone, pretrained weights, the optional extra."""

from __future__ import annotations

import sys

import pytest
import torch
from conftest import needs_transformers, toy_window

import occworlds
from occworlds.forecasters.base import RolloutCache
from occworlds.tokenizers import TokenScale

SMALL = {"hidden_size": 32, "num_layers": 2, "num_heads": 2, "intermediate_size": 64}
SCALES = (TokenScale(grid=(2, 2), codebook_size=16, code_dim=8), TokenScale(grid=(4, 4), codebook_size=32, code_dim=8))


def llama(**fields):
    return occworlds.build("forecaster", {"type": "llama", **SMALL, **fields}, scales=SCALES)


def inputs(frames: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    codes = [torch.randn(1, frames, s.code_dim, *s.grid, generator=g) for s in SCALES]
    return codes, torch.randn(1, frames, 2, generator=g), torch.eye(3)[[2] * frames][None]


@needs_transformers
def test_a_frame_sees_every_token_of_its_own_frame_and_none_later():
    """Block-causal: changing one token of frame 1 changes all of frame 1's outputs, none of frame 0's."""
    torch.manual_seed(0)
    model = llama().eval()
    codes, poses, commands = inputs()
    moved = [c.clone() for c in codes]
    moved[1][:, 1, :, 3, 3] += 1.0  # the last scene token of frame 1
    with torch.no_grad():
        a, b = model(codes, poses, commands), model(moved, poses, commands)
    for la, lb in zip(a.logits, b.logits):
        assert torch.equal(la[:, 0], lb[:, 0])
        assert (la[:, 1] - lb[:, 1]).abs().amax(dim=(0, 1)).gt(0).all()  # every place of frame 1, even the first
    assert not torch.equal(a.poses[:, 1], b.poses[:, 1])


@needs_transformers
def test_the_rollout_cache_holds_the_backbones_keys_and_values():
    torch.manual_seed(0)
    model = llama(num_kv_heads=1).eval()
    codes, poses, commands = inputs()
    cache = RolloutCache()
    with torch.no_grad():
        model([c[:, :2] for c in codes], poses[:, :2], commands[:, :2], cache=cache)
    tokens = 2 * (2 * 2 + 4 * 4 + 1)  # two frames of 20 scene tokens and an ego token
    keys = cache.slot(model)["keys.0"]
    assert cache.frames == 2 and keys.shape == (1, 1, tokens, 16)  # (B, kv heads, L, head dim)
    assert cache.nbytes == 2 * 2 * keys.nbytes  # keys and values of both layers


@needs_transformers
def test_load_backbone_takes_pretrained_llama_weights(tmp_path):
    from transformers import LlamaModel

    torch.manual_seed(0)
    model = llama()
    pretrained = LlamaModel(model.cfg.backbone_config())
    pretrained.save_pretrained(tmp_path / "llama")
    model.load_backbone(str(tmp_path / "llama"))
    theirs = pretrained.state_dict()
    assert all(torch.equal(v, theirs[k]) for k, v in model.backbone.state_dict().items())
    with pytest.raises(ValueError, match="do not fit this forecaster's backbone.*Set hidden_size"):
        llama(hidden_size=64).load_backbone(str(tmp_path / "llama"))


@needs_transformers
def test_config_errors():
    with pytest.raises(occworlds.ConfigError, match="takes no temporal mixer"):
        llama(mixer="timemixer")
    for width in (33, 30):  # heads of 16.5 and 15 channels
        with pytest.raises(occworlds.ConfigError, match="times an even head width"):
            llama(hidden_size=width)
    with pytest.raises(occworlds.ConfigError, match="multiple of num_kv_heads"):
        llama(num_kv_heads=3)


def test_without_the_extra_the_error_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "transformers", None)  # as if not installed: import raises ImportError
    assert "occllama-tiny" in occworlds.list_models()  # listed by the core install all the same
    with pytest.raises(ImportError, match=r'pip install "occworlds\[llm\]"'):
        occworlds.build_model("occllama-tiny")


@needs_transformers
def test_the_cached_rollout_passes_each_frame_through_the_backbone_once():
    """Cached: 3 observed frames, then one frame per step; recomputed: the whole history every step."""
    torch.manual_seed(0)
    model = occworlds.build_model("occllama-tiny", tokenizer={"grid_size": [32, 32, 4]}).eval()
    occ, poses, commands = toy_window(frames=7)
    seen = []
    backbone = model.forecaster.backbone
    backbone.register_forward_pre_hook(lambda _, args, kw: seen.append(kw["inputs_embeds"].shape[1]), with_kwargs=True)
    for use_cache in (True, False):
        model.forecast(occ[:, :3], poses[:, :3], commands, steps=4, use_cache=use_cache)
    per_frame = model.forecaster.cfg.tokens_per_frame  # 16 x 16 scene tokens and the ego token
    assert per_frame == 16 * 16 + 1
    cached, full = sum(seen[:4]), sum(seen[4:])
    assert cached == (3 + 1 + 1 + 1) * per_frame and full == (3 + 4 + 5 + 6) * per_frame
