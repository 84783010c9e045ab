"""Named model presets: the paper's four ablation rows at full size, and a -tiny variant of each.

A preset is a function returning a model config (data); ``build_model(name, **overrides)`` merges
overrides into it. The rows of CascadeOcc's ablation table (Cascade x TimeMixer):

| preset | tokenizer | forecaster | mixer |
|---|---|---|---|
| ``occworld`` | vqvae | occworld (U-Net) | plain |
| ``occworld-timemixer`` | vqvae | occworld (U-Net) | timemixer |
| ``cascadeocc-plain`` | vqvae2 | cascade | plain |
| ``cascadeocc`` | vqvae2 | cascade | timemixer |

and the other families, on the same parts:

| preset | tokenizer | forecaster | mixer |
|---|---|---|---|
| ``cascadeocc-residual`` | residual-vqvae (VAR / I2-World) | cascade | timemixer |
| ``occllama`` | vqvae | llama (OccLLaMA-style; needs ``occworlds[llm]``) | - |
| ``cascadeocc-dynamic-static`` | dynamic-static-vqvae (Occ-LLM's motion separation) | cascade | timemixer |
| ``occllm`` | dynamic-static-vqvae | llama (needs ``occworlds[llm]``) | - |
| ``latent-flow`` | vqvae (its continuous latent) | latent-dit, flow matching (needs ``occworlds[diffusion]``) | plain |
| ``latent-diffusion`` | vqvae (its continuous latent) | latent-dit, DDIM (needs ``occworlds[diffusion]``) | plain |
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .._utils import deep_merge
from ..registry import lookup, register

__all__ = ["TINY_GRID", "sized"]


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


@register("model", "cascadeocc-residual")
def cascadeocc_residual() -> dict[str, Any]:
    """CascadeOcc's cascade and TimeMixer over a residual multi-scale tokenizer with one shared codebook
    (VAR, Tian et al. 2024; I2-World, Liao et al. 2025) in place of the VQ-VAE-2."""
    return deep_merge(cascadeocc(), {"tokenizer": {"type": "residual-vqvae"}})


@register("model", "occllama")
def occllama() -> dict[str, Any]:
    """OccLLaMA-style (Wei et al. 2024): OccWorld's VQ-VAE and a LLaMA decoder over every frame's scene
    tokens and ego token, block-causal by frame (``pip install "occworlds[llm]"``)."""
    return {"tokenizer": {"type": "vqvae"}, "forecaster": {"type": "llama"}}


@register("model", "cascadeocc-dynamic-static")
def cascadeocc_dynamic_static() -> dict[str, Any]:
    """CascadeOcc's cascade and TimeMixer over a tokenizer that encodes the static scene and what moves
    apart (Occ-LLM's motion separation, Xu et al. 2025): the static grid first, then the dynamic one."""
    return deep_merge(cascadeocc(), {"tokenizer": {"type": "dynamic-static-vqvae"}})


@register("model", "occllm")
def occllm() -> dict[str, Any]:
    """Occ-LLM-style (Xu et al. 2025): the motion-separated tokenizer and a LLaMA decoder over both token
    grids of every frame (``pip install "occworlds[llm]"``)."""
    return {"tokenizer": {"type": "dynamic-static-vqvae"}, "forecaster": {"type": "llama"}}


@register("model", "latent-flow")
def latent_flow() -> dict[str, Any]:
    """OccFM / DOME-style: a DiT that draws the next frame's continuous latent by flow matching (Euler
    steps), conditioned on a causal context of the past and the ego trajectory
    (``pip install "occworlds[diffusion]"``)."""
    return {"tokenizer": {"type": "vqvae"}, "forecaster": {"type": "latent-dit", "scheduler": "flow-euler"}}


@register("model", "latent-diffusion")
def latent_diffusion() -> dict[str, Any]:
    """DOME-style: the latent DiT as a diffusion model (DDPM noise, v-prediction, DDIM sampling)."""
    forecaster = {"scheduler": "ddim", "scheduler_options": {"prediction_type": "v_prediction"}}
    return deep_merge(latent_flow(), {"forecaster": forecaster})


# CPU-sized variants: each part takes its family's "tiny" size (its class's ``sizes``), on a 64 x 64 x 8
# grid of 0.4 m voxels: a few M parameters, small enough to train in minutes on a laptop CPU and to ship
# inside the package (the zoo's bundled model).
TINY_GRID: dict[str, Any] = {"tokenizer": {"grid_size": [64, 64, 8]}, "forecaster": {"grid_extent": [25.6, 25.6]}}


def sized(config: dict[str, Any], size: str) -> dict[str, Any]:
    """A model config with each part at its family's named size; the families know what it means."""
    parts = {part: lookup(part, config[part]["type"]).size(size) for part in ("tokenizer", "forecaster")}
    return deep_merge(config, parts)


def _register_tiny(name: str, full: Callable[[], dict[str, Any]]) -> None:
    def preset() -> dict[str, Any]:
        return deep_merge(sized(full(), "tiny"), TINY_GRID)

    preset.__doc__ = f"{name} at CPU size: 64 x 64 x 8 grid, about 2 M parameters."
    preset.size = "tiny"  # a part replaced by another family takes that family's tiny size (models.factory)
    register("model", f"{name}-tiny")(preset)


for _name, _full in [
    ("occworld", occworld),
    ("occworld-timemixer", occworld_timemixer),
    ("cascadeocc-plain", cascadeocc_plain),
    ("cascadeocc", cascadeocc),
    ("cascadeocc-residual", cascadeocc_residual),
    ("occllama", occllama),
    ("cascadeocc-dynamic-static", cascadeocc_dynamic_static),
    ("occllm", occllm),
    ("latent-flow", latent_flow),
    ("latent-diffusion", latent_diffusion),
]:
    _register_tiny(_name, _full)
