"""``save_pretrained`` and ``push_to_hub`` as methods of the two things that can be saved."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

__all__ = ["HubMixin"]


class HubMixin:
    """Mixed into :class:`~occworlds.models.WorldModel` and :class:`~occworlds.tokenizers.Tokenizer`.

    The functions live in :mod:`occworlds.hub`, which builds models and so imports their modules: the
    methods import it when called.
    """

    def save_pretrained(
        self, folder: str | Path, *, card: dict[str, Any] | None = None, dtype: torch.dtype | None = None
    ) -> Path:
        """Save to `folder` (config.json, model.safetensors, README.md); see :func:`occworlds.hub.save_pretrained`."""
        from .hub import save_pretrained

        return save_pretrained(self, folder, card=card, dtype=dtype)

    def push_to_hub(self, repo_id: str, **kwargs: Any) -> str:
        """Upload to a Hugging Face repo and return the commit; see :func:`occworlds.hub.push_to_hub`."""
        from .hub import push_to_hub

        return push_to_hub(self, repo_id, **kwargs)
