"""Every built-in component passes the conformance kit plugins are held to; broken ones fail it, by name."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import torch
from conftest import needs_diffusers, needs_transformers

from occworlds.mixers import MixerConfig, TemporalMixer
from occworlds.quantizers import VectorQuantizer
from occworlds.testing import (
    ConformanceError,
    check_forecaster,
    check_mixer,
    check_model,
    check_quantizer,
    check_tokenizer,
)

SMALL_VQVAE = {"base_channels": 16, "z_channels": 16, "code_dim": 8, "codebook_size": 32}


@pytest.mark.parametrize(
    "spec",
    [
        {"type": "vqvae", **SMALL_VQVAE},
        {"type": "vqvae2", **SMALL_VQVAE, "level_channels": 16},
        {"type": "vqvae2", **SMALL_VQVAE, "level_channels": 16, "quantizer": ["lfq", "ema-vq", "vq"]},
        {"type": "residual-vqvae", **SMALL_VQVAE},
        {"type": "residual-vqvae", **SMALL_VQVAE, "shared_codebook": False, "quantizer": ["lfq", "ema-vq", "vq"]},
        {"type": "dynamic-static-vqvae", **SMALL_VQVAE, "dynamic_codebook_size": 16, "quantizer": ["ema-vq", "lfq"]},
    ],
    ids=["vqvae", "vqvae2", "vqvae2-per-level", "residual-vqvae", "residual-vqvae-per-scale", "dynamic-static"],
)
def test_builtin_tokenizers_conform(spec):
    check_tokenizer(spec)


@pytest.mark.parametrize("spec", ["vq", "ema-vq", "lfq", {"type": "vq", "legacy": False, "dead_code_threshold": 1.0}])
def test_builtin_quantizers_conform(spec):
    check_quantizer(spec)


@pytest.mark.parametrize("spec", ["plain", "timemixer", {"type": "timemixer", "coarse_padding": "valid"}])
def test_builtin_mixers_conform(spec):
    check_mixer(spec)


OCCWORLD = {"type": "occworld", "channels": [16, 32, 64], "temporal_layers": 1, "pose_layers": 1, "num_heads": 2}
CASCADE = {"type": "cascade", "base_width": 16, "pose_dim": 16, "num_heads": 2}
FORECASTERS = {
    "occworld": (OCCWORLD, [[(8, 8)], [(12, 8)]]),
    "cascade": (CASCADE, [[(2, 2), (4, 4), (8, 8)], [(2, 2), (3, 4), (6, 8)]]),
    "cascade-timemixer-context": ({**CASCADE, "mixer": "timemixer", "guidance": "context"}, [[(4, 4), (8, 8)]]),
}
LLAMA = {"type": "llama", "hidden_size": 32, "num_layers": 2, "num_heads": 2, "intermediate_size": 64}
LLAMA_FORECASTERS = {
    "llama": (LLAMA, [[(8, 8)], [(12, 8)]]),
    "llama-multiscale-gqa": ({**LLAMA, "num_kv_heads": 1}, [[(2, 2), (4, 4), (8, 8)], [(2, 2), (3, 4), (6, 8)]]),
    "llama-ego-moving": ({**LLAMA, "ego_conditioning": True, "motion_compensation": True}, [[(4, 4), (8, 8)]]),
}


@pytest.mark.parametrize("spec, scales", FORECASTERS.values(), ids=FORECASTERS.keys())
def test_builtin_forecasters_conform(spec, scales):
    check_forecaster(spec, scales=scales)


@needs_transformers
@pytest.mark.parametrize("spec, scales", LLAMA_FORECASTERS.values(), ids=LLAMA_FORECASTERS.keys())
def test_llama_forecasters_conform(spec, scales):
    check_forecaster(spec, scales=scales)


LATENT = {"type": "latent-dit", "width": 16, "context_layers": 1, "denoiser_layers": 1, "num_heads": 2}
LATENT_FORECASTERS = {
    "latent-flow": LATENT,
    "latent-ddim-timemixer-ego-moving": {
        **LATENT,
        "scheduler": "ddim",
        "scheduler_options": {"prediction_type": "v_prediction"},
        "mixer": "timemixer",
        "ego_conditioning": True,
        "motion_compensation": True,
    },
}


@needs_diffusers
@pytest.mark.parametrize("spec", LATENT_FORECASTERS.values(), ids=LATENT_FORECASTERS.keys())
def test_latent_forecasters_conform(spec):
    check_forecaster(spec, scales=[[(8, 8)], [(6, 4)]])


TINY_PRESETS = ["occworld-tiny", "cascadeocc-tiny", "cascadeocc-residual-tiny", "cascadeocc-dynamic-static-tiny"]
WITH_LLM = [pytest.param(name, marks=needs_transformers) for name in ("occllama-tiny", "occllm-tiny")]
WITH_DIFFUSERS = [pytest.param(name, marks=needs_diffusers) for name in ("latent-flow-tiny", "latent-diffusion-tiny")]


@pytest.mark.parametrize("preset", [*TINY_PRESETS, *WITH_LLM, *WITH_DIFFUSERS])
def test_tiny_presets_train_and_forecast(preset):
    # A denoising loss starts in its noise floor's neighbourhood: 12 steps to fall by the kit's 30 %, not 8.
    check_model(preset, steps=12 if preset.startswith("latent-") else 8)


# ---- components that break the contract fail it, saying which check and why -----------------------
def _register_mixer(registry, name: str, forward, *, dead_layer: bool = False):
    @registry.register("mixer", name)
    class Broken(TemporalMixer):
        @dataclass(kw_only=True)
        class Config(MixerConfig):
            pass

        def __init__(self, config=None, /, **fields):
            super().__init__(config, **fields)
            self.proj = torch.nn.Linear(self.cfg.context_dim, self.cfg.dim)
            if dead_layer:
                self.unused = torch.nn.Linear(self.cfg.dim, self.cfg.dim)

        def forward(self, query, context):
            return forward(self, query, context)

    return Broken


def test_a_mixer_that_looks_at_the_future_fails_causality(fresh_registry):
    # A cumulative sum from the end: every frame sees the frames after it.
    _register_mixer(fresh_registry, "bad:peeking", lambda self, q, c: self.proj(c).flip(1).cumsum(1).flip(1))
    with pytest.raises(ConformanceError, match=r"mixer 'bad:peeking' fails 'causality at 3 frames': .*frames > 0"):
        check_mixer("bad:peeking")


def test_a_mixer_with_a_dead_parameter_fails_gradients(fresh_registry):
    _register_mixer(fresh_registry, "bad:dead", lambda self, q, c: self.proj(c), dead_layer=True)
    with pytest.raises(
        ConformanceError, match=r"'gradients': .*no gradient reached \['unused.weight', 'unused.bias'\]"
    ):
        check_mixer("bad:dead")


def test_a_mixer_of_the_wrong_shape_fails_shapes(fresh_registry):
    _register_mixer(fresh_registry, "bad:shape", lambda self, q, c: self.proj(c)[:, :1])
    with pytest.raises(ConformanceError, match=r"'shapes at dim 16, context 24, 3 frames': .*output \(3, 1, 16\)"):
        check_mixer("bad:shape")


def test_a_mixer_that_draws_random_numbers_fails_determinism(fresh_registry):
    _register_mixer(fresh_registry, "bad:noisy", lambda self, q, c: self.proj(c) + torch.randn_like(q))
    with pytest.raises(ConformanceError, match=r"'determinism at 3 frames': .*random numbers in forward"):
        check_mixer("bad:noisy")  # said as it is, not as a causality failure


def test_a_mixer_that_mixes_the_batch_fails_batch_independence(fresh_registry):
    # Subtracting a mean over the batch: a sample's output depends on what else is in its batch.
    _register_mixer(fresh_registry, "bad:batchy", lambda self, q, c: self.proj(c) - self.proj(c).mean(0, keepdim=True))
    with pytest.raises(ConformanceError, match=r"'batch independence at 3 frames': .*sample 0's output changed by"):
        check_mixer("bad:batchy")


def test_a_mixer_that_looks_ahead_only_on_long_sequences_fails_at_16_frames(fresh_registry):
    def forward(self, q, c):
        out = self.proj(c)
        return out.flip(1).cumsum(1).flip(1) if q.shape[1] > 6 else out

    _register_mixer(fresh_registry, "bad:late-peek", forward)
    with pytest.raises(ConformanceError, match=r"'causality at 16 frames'"):
        check_mixer("bad:late-peek")


def _register_quantizer(registry, name: str, quantize_vectors):
    return registry.register("quantizer", name)(
        type("Broken", (VectorQuantizer,), {"quantize_vectors": quantize_vectors})
    )


def test_a_quantizer_whose_output_is_not_its_codes_fails(fresh_registry):
    def unquantized(self, flat):  # forgets to replace the vectors by their codes
        _, ids, loss, stats = VectorQuantizer.quantize_vectors(self, flat)
        return flat, ids, loss, stats

    _register_quantizer(fresh_registry, "bad:passthrough", unquantized)
    with pytest.raises(ConformanceError, match=r"'quantized == embed\(indices\)'.*differ from embed\(indices\)"):
        check_quantizer("bad:passthrough")


def test_a_quantizer_with_ids_beyond_its_codebook_fails(fresh_registry):
    def off_by_one(self, flat):
        quantized, ids, loss, stats = VectorQuantizer.quantize_vectors(self, flat)
        return quantized, ids + 1, loss, stats

    _register_quantizer(fresh_registry, "bad:ids", off_by_one)
    with pytest.raises(ConformanceError, match=r"ids out of \[0, codebook_size\)"):
        check_quantizer("bad:ids")


def _register_tokenizer(registry, name: str, **methods):
    from occworlds.tokenizers import VQVAE

    return registry.register("tokenizer", name)(type("Broken", (VQVAE,), methods))


def test_a_tokenizer_whose_quantize_codes_are_not_its_codebooks_fails(fresh_registry):
    from occworlds.tokenizers import VQVAE

    def quantize(self, occ):
        return [q._replace(codes=q.codes + 0.5) for q in VQVAE.quantize(self, occ)]

    _register_tokenizer(fresh_registry, "bad:codes", quantize=quantize)
    with pytest.raises(ConformanceError, match=r"quantize\(\).codes of scale 0 differ from embed\(encode\(\)\) by 0.5"):
        check_tokenizer({"type": "bad:codes", **SMALL_VQVAE}, grids=[(16, 16, 4)], frames=[1])


def test_a_tokenizer_whose_codebooks_break_its_scales_fails(fresh_registry):
    from occworlds.tokenizers import VQVAE

    _register_tokenizer(fresh_registry, "bad:books", codebooks=lambda self: [b[:16] for b in VQVAE.codebooks(self)])
    with pytest.raises(ConformanceError, match=r"the codebook of scale 0 is \(16, 8\), its scale promises \(32, 8\)"):
        check_tokenizer({"type": "bad:books", **SMALL_VQVAE}, grids=[(16, 16, 4)], frames=[1])


# ---- the eleven broken parts that passed the kit before (issue 45), each failing it by name -------------
def _register_forecaster(registry, name: str, forward):
    from occworlds.forecasters import CascadeForecaster

    return registry.register("forecaster", name)(type("Broken", (CascadeForecaster,), {"forward": forward}))


def test_a_forecaster_that_asks_guide_for_the_scale_it_predicts_fails(fresh_registry):
    from occworlds.forecasters import CascadeForecaster

    def forward(self, codes, rel_poses, commands, *, guide=None, cache=None):
        finest = len(self.scales) - 1
        B, T = codes[finest].shape[:2]
        target = guide(finest, torch.zeros(B, T, self.scales[finest].codebook_size, *self.scales[finest].grid))
        out = CascadeForecaster.forward(self, codes, rel_poses, commands, guide=guide, cache=cache)
        out.logits[finest] = out.logits[finest] + target.mean(2, keepdim=True)  # frame t+1's answer read in
        return out

    _register_forecaster(fresh_registry, "bad:self-guided", forward)
    with pytest.raises(ConformanceError, match=r"asked guide\(1, \.\.\.\) with other logits than its own"):
        check_forecaster({**CASCADE, "type": "bad:self-guided"}, scales=[[(4, 4), (8, 8)]])


def test_a_forecaster_that_looks_ahead_only_past_four_frames_fails_at_five(fresh_registry):
    from occworlds.forecasters import CascadeForecaster

    def forward(self, codes, rel_poses, commands, *, guide=None, cache=None):
        out = CascadeForecaster.forward(self, codes, rel_poses, commands, guide=guide, cache=cache)
        if codes[0].shape[1] > 4:  # position 0 reads frame 1
            peek = torch.zeros_like(out.logits[-1])
            peek[:, :1] = codes[0][:, 1:2].mean()
            out.logits[-1] = out.logits[-1] + peek
        return out

    _register_forecaster(fresh_registry, "bad:late-look", forward)
    with pytest.raises(ConformanceError, match=r"'causality at 5 frames': .*changing frames > 0 changed scale 1"):
        check_forecaster({**CASCADE, "type": "bad:late-look"}, scales=[[(4, 4), (8, 8)]])


def test_a_mixer_that_memoises_its_output_per_shape_fails_fresh_inputs(fresh_registry):
    def forward(self, q, c):
        memo = self.__dict__.setdefault("memo", {})
        if self.training:
            return self.proj(c)
        return memo.setdefault(tuple(q.shape), self.proj(c))

    _register_mixer(fresh_registry, "bad:memo", forward)
    with pytest.raises(ConformanceError, match=r"'fresh inputs at 3 frames': .*outputs kept from an earlier call"):
        check_mixer("bad:memo")


def test_a_mixer_that_returns_float64_under_autocast_fails(fresh_registry):
    def forward(self, q, c):
        out = self.proj(c)
        return out.double() if torch.is_autocast_enabled("cpu") else out

    _register_mixer(fresh_registry, "bad:wide", forward)
    with pytest.raises(ConformanceError, match=r"'bf16 autocast': .*the output is torch.float64 under bf16 autocast"):
        check_mixer("bad:wide")


def test_a_mixer_whose_step_returns_float64_fails_the_incremental_step(fresh_registry):
    broken = _register_mixer(fresh_registry, "bad:wide-step", lambda self, q, c: self.proj(c))
    broken.step = lambda self, q, c, cache: TemporalMixer.step(self, q, c, cache).double()
    with pytest.raises(
        ConformanceError, match=r"'incremental step at 3 frames, growing cache': .*step\(\) returns \['torch.float64'\]"
    ):
        check_mixer("bad:wide-step")


def test_a_mixer_whose_running_statistics_are_not_saved_fails_save_load_after_training(fresh_registry):
    def forward(self, q, c):
        if "mean" not in self._buffers:
            self.register_buffer("mean", torch.zeros(self.cfg.dim), persistent=False)
        out = self.proj(c)
        if self.training:
            self.mean.mul_(0.5).add_(out.detach().mean((0, 1)), alpha=0.5)
        return out - self.mean

    _register_mixer(fresh_registry, "bad:forgetful", forward)
    with pytest.raises(ConformanceError, match=r"'save/load after training': .*after training calls, outputs changed"):
        check_mixer("bad:forgetful")


def test_a_quantizer_wrong_in_training_mode_only_fails(fresh_registry):
    def shifted(self, flat):
        quantized, ids, loss, stats = VectorQuantizer.quantize_vectors(self, flat)
        return (quantized + 1 if self.training else quantized), ids, loss, stats

    _register_quantizer(fresh_registry, "bad:train-only", shifted)
    with pytest.raises(ConformanceError, match=r"'quantized == embed\(indices\) in training mode'"):
        check_quantizer("bad:train-only")


def test_an_ema_quantizer_whose_statistics_are_not_saved_fails_save_load_after_training(fresh_registry):
    from occworlds.quantizers import EMAVectorQuantizer

    @fresh_registry.register("quantizer", "bad:ema")
    class Broken(EMAVectorQuantizer):
        def __init__(self, config=None, /, **fields):
            super().__init__(config, **fields)
            self._non_persistent_buffers_set |= {"cluster_size", "embed_avg"}  # left out of the state dict

    with pytest.raises(ConformanceError, match=r"'save/load after training': .*one more training call"):
        check_quantizer("bad:ema")


@pytest.mark.parametrize("method", ["decode_codes", "decode"])
def test_a_tokenizer_that_mixes_the_batch_fails_batch_independence(fresh_registry, method):
    from occworlds.tokenizers import VQVAE

    def mixing(self, values):
        out = getattr(VQVAE, method)(self, values)
        return out + out.mean(0, keepdim=True)

    _register_tokenizer(fresh_registry, f"bad:{method.replace('_', '-')}", **{method: mixing})
    with pytest.raises(ConformanceError, match=rf"'batch independence at grid .*{method}: sample 0's output changed"):
        check_tokenizer({"type": f"bad:{method.replace('_', '-')}", **SMALL_VQVAE}, grids=[(16, 16, 4)], frames=[1])


def test_a_tokenizer_that_embeds_its_input_gets_int64_and_works_in_a_forecast(fresh_registry):
    """The occupancy contract: uint8 from the data or int64 from a user, a tokenizer's quantize receives
    checked int64 ids (an embedding lookup needs them), and so does every caller's path."""
    from occworlds.tokenizers import VQVAE

    def quantize(self, occ):
        assert occ.dtype == torch.long, occ.dtype
        torch.nn.functional.embedding(occ, torch.eye(self.num_classes))  # fails on uint8
        return VQVAE.quantize(self, occ)

    _register_tokenizer(fresh_registry, "plug:embedding", quantize=quantize)
    check_tokenizer({"type": "plug:embedding", **SMALL_VQVAE}, grids=[(16, 16, 4)], frames=[1])
    check_model("occworld-tiny", tokenizer={"type": "plug:embedding"})  # fed the data's uint8, as forecasts are
