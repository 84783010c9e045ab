"""Named model presets: the paper's four ablation rows at full size, and a -tiny variant of each.

A preset is a function returning a model config (data); ``build_model(name, **overrides)`` merges
overrides into it. The rows of CascadeOcc's ablation table (Cascade x TimeMixer):

| preset | tokenizer | forecaster | mixer |
|---|---|---|---|
| ``occworld`` | vqvae | occworld (U-Net) | plain |
| ``occworld-timemixer`` | vqvae | occworld (U-Net) | timemixer |
| ``cascadeocc-plain`` | vqvae2 | cascade | plain |
| ``cascadeocc`` | vqvae2 | cascade | timemixer |
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .._utils import deep_merge
from ..registry import register

__all__ = ["TINY"]


@register("model", "occworld")
def occworld() -> dict[str, Any]:
    """OccWorld (Zheng et al., ECCV 2024): VQ-VAE, U-Net transformer with plain temporal attention."""
    return {"tokenizer": {"type": "vqvae"}, "forecaster": {"type": "occworld", "mixer": {"type": "plain"}}}


@register("model", "occworld-timemixer")
def occworld_timemixer() -> dict[str, Any]:
    """Ablation: OccWorld's VQ-VAE and U-Net transformer with CascadeOcc's TimeMixer, no cascade."""
    return {"tokenizer": {"type": "vqvae"}, "forecaster": {"type": "occworld", "mixer": {"type": "timemixer"}}}


@register("model", "cascadeocc-plain")
def cascadeocc_plain() -> dict[str, Any]:
    """Ablation: CascadeOcc's VQ-VAE-2 and cascade of scale transformers with plain temporal attention."""
    return {
        "tokenizer": {"type": "vqvae2"},
        "forecaster": {"type": "cascade", "mixer": {"type": "plain"}},
        "soft_labels": True,
    }


@register("model", "cascadeocc")
def cascadeocc() -> dict[str, Any]:
    """CascadeOcc (Hwang et al., 2026): VQ-VAE-2, cascade of scale transformers, TimeMixer, soft labels."""
    return {
        "tokenizer": {"type": "vqvae2"},
        "forecaster": {"type": "cascade", "mixer": {"type": "timemixer"}},
        "soft_labels": True,
    }


# CPU-sized variants: a 64 x 64 x 8 grid (32 x 32 finest tokens, one per 2 x 2 columns), a few M
# parameters, small enough to train in minutes on a laptop CPU and to ship inside the package (the
# zoo's bundled model). Their token grid is finer than the full-size 4 x 4 columns per token because
# at 64 x 64 x 8 a 4 x 4 x 8 token cannot hold the small classes: 512 codes cover 6.5 % of the
# synthetic world's 4 x 4 patches that hold one, 84 % of the 2 x 2 ones (docs/tokenizers.md).
TINY: dict[str, Any] = {
    "tokenizer": {
        "grid_size": [64, 64, 8],
        # 2 x 2 columns folded into channels and one ResNet level on the token grid: the same tokens as
        # two levels, learnt several times faster per step on a CPU (docs/tokenizers.md, "Patches").
        "patch_size": 2,
        "channel_mult": [1],
        "attn_levels": [],
        "base_channels": 32,
        "z_channels": 32,
        "code_dim": 32,
        "codebook_size": 512,
        # OccWorld's learned codebook collapses to a handful of codes at this size (perplexity < 5 of
        # 256 after 200 steps); EMA updates, k-means seeding and dead-code restarts keep it in use.
        "quantizer": {"ema": True, "kmeans_init": True, "dead_code_threshold": 0.02},
    },
    "forecaster": {"num_heads": 4, "grid_extent": [25.6, 25.6]},  # 64 voxels x 0.4 m
}
_TINY_TOKENIZER = {"vqvae2": {"level_channels": 32}}
_TINY_FORECASTER = {
    "occworld": {"channels": [16, 32, 64], "temporal_layers": 2, "pose_layers": 1},
    "cascade": {"base_width": 16, "pose_dim": 32},
}


def _register_tiny(name: str, full: Callable[[], dict[str, Any]]) -> None:
    def preset() -> dict[str, Any]:
        config = full()
        tokenizer, forecaster = config["tokenizer"]["type"], config["forecaster"]["type"]
        tiny = deep_merge(
            TINY,
            {"tokenizer": _TINY_TOKENIZER.get(tokenizer, {}), "forecaster": _TINY_FORECASTER.get(forecaster, {})},
        )
        return deep_merge(config, tiny)

    preset.__doc__ = f"{name} at CPU size: 64 x 64 x 8 grid, about 2 M parameters."
    register("model", f"{name}-tiny")(preset)


for _name, _full in [
    ("occworld", occworld),
    ("occworld-timemixer", occworld_timemixer),
    ("cascadeocc-plain", cascadeocc_plain),
    ("cascadeocc", cascadeocc),
]:
    _register_tiny(_name, _full)
