"""An OccLLaMA-style forecaster: a LLaMA decoder over every frame's scene tokens and its ego token.

OccLLaMA (Wei et al. 2024, arXiv 2409.03272) tokenizes each scene with a VQ-VAE-like tokenizer and lets a
LLaMA decoder predict the next scene's tokens and the ego action. Here the backbone is Hugging Face
``transformers``' ``LlamaModel`` (RMSNorm, rotary embeddings, SwiGLU), an optional extra::

    pip install "occworlds[llm]"

The sequence holds, per frame, its scene tokens (every scale's grid flattened, coarse first: the code
vector projected to the model width plus a learned embedding of its scale) and then one ego token
(OccWorld's pose encoder of the frame's ego step and command), with rotary positions running over the
whole sequence. Attention is block-causal: every token of frame t sees all tokens of frames <= t.
Frame t's scene token i is read out as the logits of token i of frame t+1 (a linear head per scale) and
frame t's ego token as the ego motion to frame t+1 per driving mode (OccWorld's pose decoder), so that
the forecaster meets the protocol of every other one and rolls out one frame per pass, through the
backbone's own key/value cache. What this leaves of OccLLaMA's design is listed in
docs/design-decisions.md, "The LLaMA forecaster".

A user with pretrained language-model weights of the same shape starts the backbone from them with
:meth:`LlamaForecaster.load_backbone`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from einops import rearrange
from torch import nn

from ..config import ConfigError, split_spec
from ..errors import InputError, MissingExtraError
from ..registry import register
from .base import Forecaster, ForecasterConfig, ForecastOutput, Guide, RolloutCache
from .blocks import PoseDecoder, PoseEncoder

__all__ = ["LlamaForecaster", "LlamaForecasterConfig"]

INSTALL = 'pip install "occworlds[llm]"'


def _transformers() -> Any:
    try:
        import transformers
    except ImportError as error:  # the core install does not need it
        raise MissingExtraError(f"The llama forecaster needs Hugging Face transformers: {INSTALL}.") from error
    return transformers


@dataclass(kw_only=True)
class LlamaForecasterConfig(ForecasterConfig):
    """The LLaMA backbone's shape (``transformers.LlamaConfig``'s fields) besides every forecaster's fields."""

    hidden_size: int = 512
    num_layers: int = 8
    intermediate_size: int = 1376  # SwiGLU width, about 8/3 of hidden_size as LLaMA's
    num_kv_heads: int | None = None  # grouped-query attention; None: one per head
    rope_theta: float = 10000.0
    rms_norm_eps: float = 1e-6

    def __post_init__(self) -> None:
        super().__post_init__()
        if split_spec("mixer", self.mixer)[0] != "plain":
            raise ConfigError(
                f"The llama forecaster attends over frames with LLaMA's own attention and takes no temporal mixer; "
                f"got mixer {self.mixer!r}. Leave mixer unset."
            )
        if self.hidden_size % self.num_heads or (self.hidden_size // self.num_heads) % 2:
            raise ConfigError(
                f"hidden_size {self.hidden_size} must be num_heads {self.num_heads} times an even head width "
                "(rotary embeddings turn pairs of channels)."
            )
        if self.num_kv_heads is not None and self.num_heads % self.num_kv_heads:
            raise ConfigError(f"num_heads {self.num_heads} must be a multiple of num_kv_heads {self.num_kv_heads}.")

    @property
    def tokens_per_frame(self) -> int:
        """Scene tokens of every scale, and the ego token."""
        return sum(s.grid[0] * s.grid[1] for s in self.scales) + 1

    def backbone_config(self) -> Any:
        """The ``transformers.LlamaConfig`` of the backbone."""
        return _transformers().LlamaConfig(
            vocab_size=1,  # inputs are embeddings: the token table is dropped (see LlamaForecaster)
            bos_token_id=None,
            eos_token_id=None,
            hidden_size=self.hidden_size,
            intermediate_size=self.intermediate_size,
            num_hidden_layers=self.num_layers,
            num_attention_heads=self.num_heads,
            num_key_value_heads=self.num_kv_heads or self.num_heads,
            max_position_embeddings=self.max_frames * self.tokens_per_frame,
            rms_norm_eps=self.rms_norm_eps,
            rope_parameters={"rope_type": "default", "rope_theta": self.rope_theta},
            attn_implementation="sdpa",
        )


@register("forecaster", "llama")
class LlamaForecaster(Forecaster):
    """A LLaMA decoder over the flattened scene tokens and ego token of every frame, block-causal by frame."""

    Config = LlamaForecasterConfig
    cfg: LlamaForecasterConfig
    supports_cache = True
    sizes: ClassVar[dict[str, dict[str, Any]]] = {
        "tiny": {"hidden_size": 128, "num_layers": 2, "num_heads": 4, "intermediate_size": 344}
    }

    def __init__(self, config: LlamaForecasterConfig | None = None, /, **fields: object) -> None:
        super().__init__(config, **fields)
        cfg, width = self.cfg, self.cfg.hidden_size
        self.code_in = nn.ModuleList(nn.Linear(s.code_dim, width) for s in cfg.scales)
        self.scale_embeddings = nn.Parameter(torch.zeros(len(cfg.scales), width))
        self.pose_encoder = PoseEncoder(width, pose_dims=self.pose_dims)
        self.ego_proj = nn.Linear(width, width) if cfg.ego_conditioning else None
        self.backbone = _transformers().LlamaModel(cfg.backbone_config())
        del self.backbone.embed_tokens  # every input is an embedding; no token ids
        self.heads = nn.ModuleList(nn.Linear(width, s.codebook_size) for s in cfg.scales)
        self.pose_decoder = PoseDecoder(width, cfg.num_modes, pose_dims=self.pose_dims)

    def load_backbone(self, name_or_path: str, **kwargs: Any) -> None:
        """Start the backbone from pretrained LLaMA weights (a Hub id or a folder, through
        ``LlamaModel.from_pretrained``); their shapes must be this config's, and the token table is dropped."""
        pretrained = _transformers().LlamaModel.from_pretrained(name_or_path, **kwargs)
        state = {k: v for k, v in pretrained.state_dict().items() if not k.startswith("embed_tokens.")}
        ours = self.backbone.state_dict()
        if state.keys() != ours.keys() or any(v.shape != ours[k].shape for k, v in state.items()):
            shapes = {k: (tuple(v.shape), tuple(ours[k].shape)) for k, v in state.items() if k in ours}
            differ = {k: pair for k, pair in shapes.items() if pair[0] != pair[1]}
            raise InputError(
                f"The weights at {name_or_path!r} do not fit this forecaster's backbone: shapes (theirs, ours) "
                f"{dict(list(differ.items())[:3])}; {len(state)} tensors against {len(ours)}. Set hidden_size, "
                "num_layers, num_heads, num_kv_heads and intermediate_size to the pretrained model's."
            )
        self.backbone.load_state_dict(state, strict=True)

    def embed_frames(self, codes: list[torch.Tensor], rel_poses: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """Codes [(B, T, D_k, h_k, w_k)] and the ego history -> (B, T, N + 1, C): every frame's N scene
        tokens, coarse first, then its ego token."""
        ego = self.pose_encoder(rel_poses, commands)  # (B, T, C)
        scene = []
        for k, c in enumerate(codes):
            vectors = rearrange(self.query_codes(c, rel_poses), "b t d h w -> b t (h w) d")
            scene.append(self.code_in[k](vectors) + self.scale_embeddings[k])
        scene = torch.cat(scene, dim=2)  # (B, T, N, C)
        if self.ego_proj is not None:  # ForecasterConfig.ego_conditioning
            scene = scene + self.ego_proj(ego)[:, :, None]
        return torch.cat([scene, ego[:, :, None]], dim=2)

    def forward(
        self,
        codes: list[torch.Tensor],
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        *,
        guide: Guide | None = None,  # every scale is read out at once: nothing to guide
        cache: RolloutCache | None = None,
    ) -> ForecastOutput:
        # Hugging Face's own cache keeps the keys: the frames fed so far count as an int here.
        first = cache.frames if cache is not None else 0  # absolute index of the first frame given
        tokens = self.embed_frames(codes, rel_poses, commands)  # (B, T, N + 1, C)
        B, T, n = tokens.shape[:3]
        frame_of = torch.arange(first + T, device=tokens.device).repeat_interleave(n)  # (L,) frame of each position
        attend = frame_of[None, :] <= frame_of[first * n :, None]  # (T n, L): all of frames <= one's own
        past = self._past(cache)
        out = self.backbone(
            inputs_embeds=rearrange(tokens, "b t n c -> b (t n) c"),
            attention_mask=attend.expand(B, 1, -1, -1),
            position_ids=torch.arange(first * n, (first + T) * n, device=tokens.device)[None],
            cache=past,
            use_cache=past is not None,
        )
        if cache is not None:
            self._keep(cache, out.cache)
        hidden = rearrange(out.last_hidden_state, "b (t n) c -> b t n c", t=T)
        logits, start = [], 0
        for scale, head in zip(self.scales, self.heads):
            h, w = scale.grid
            logits.append(rearrange(head(hidden[:, :, start : start + h * w]), "b t (h w) v -> b t v h w", h=h))
            start += h * w
        poses = self.pose_decoder(hidden[:, :, -1])  # (B, T, M, 2)
        return ForecastOutput(logits, poses, [poses])

    # ---- the rollout cache: the backbone's keys and values of every layer --------------------
    def _past(self, cache: RolloutCache | None) -> Any:
        if cache is None:
            return None
        past = _transformers().DynamicCache()
        slot = cache.slot(self)
        for i in range(self.cfg.num_layers):
            if f"keys.{i}" in slot:
                past.update(slot[f"keys.{i}"], slot[f"values.{i}"], i)
        return past

    def _keep(self, cache: RolloutCache, past: Any) -> None:
        slot = cache.slot(self)
        for i, layer in enumerate(past.layers):
            slot[f"keys.{i}"], slot[f"values.{i}"] = layer.keys, layer.values
