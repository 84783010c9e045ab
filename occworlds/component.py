"""The base class of every registered building block (tokenizers, mixers, forecasters)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

from torch import nn

from .config import Config
from .errors import WrongTypeError
from .hub import HubMixin
from .registry import UnknownComponentError

__all__ = ["Component"]


class Component(nn.Module, HubMixin):
    """An ``nn.Module`` built from a validated :class:`~occworlds.config.Config`.

    Subclasses declare ``Config`` and read their hyperparameters from ``self.cfg``. Build one from a
    config object or from fields: ``VQVAE(VQVAE.Config(codebook_size=1024))`` or
    ``VQVAE(codebook_size=1024)``. :attr:`config` gives the spec back as data, so that
    ``occworlds.build(kind, module.config)`` rebuilds the same architecture, and
    ``save_pretrained`` / ``from_pretrained`` / ``push_to_hub`` (:class:`~occworlds.hub.HubMixin`) store it.
    """

    Config: ClassVar[type[Config]] = Config
    registered_name: ClassVar[str]
    # Named sizes of this family, as field overrides of its config: ``{"tiny": {...}}``. A model preset
    # such as ``cascadeocc-tiny`` asks each of its parts for its own "tiny", so that a family's sizes
    # live with its class and the presets only compose them.
    sizes: ClassVar[Mapping[str, Mapping[str, Any]]] = {}

    @classmethod
    def size(cls, name: str) -> dict[str, Any]:
        """The config fields of the named size, e.g. ``VQVAE2.size("tiny")``; an error lists the sizes."""
        if name not in cls.sizes:
            known = ", ".join(cls.sizes) or "none"
            raise UnknownComponentError(f"{cls.__name__} has no size {name!r} (its sizes: {known}).")
        return dict(cls.sizes[name])

    def __init__(self, config: Config | None = None, /, **fields: Any) -> None:
        super().__init__()
        if config is None:
            config = self.Config.from_dict(fields, owner=type(self).__name__)
        elif fields:
            config = config.replace(**fields)
        if not isinstance(config, self.Config):
            raise WrongTypeError(
                f"{type(self).__name__} takes a {self.Config.__qualname__}, got {type(config).__qualname__}."
            )
        self.cfg = config

    @property
    def config(self) -> dict[str, Any]:
        """The full spec of this component as JSON-able data, with its registered ``type``."""
        name = type(self).__dict__.get("registered_name")
        if name is None:
            raise WrongTypeError(
                f"{type(self).__name__} is not registered, so its config cannot name a type. "
                "Register it with @occworlds.register(kind, name)."
            )
        return {"type": name, **self.cfg.to_dict()}
