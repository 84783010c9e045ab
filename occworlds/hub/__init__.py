"""Checkpoints on disk, in the zoo and on the Hugging Face Hub, in layers:

- :mod:`.format`: the saved folder (config.json, model.safetensors, card.json, README.md), read and checked;
- :mod:`.download`: files from the Hub, cached, at checked revisions;
- :mod:`.zoo`: the catalogue of named checkpoints (``cascadeocc-tiny.synthetic``), pinned and hashed;
- :mod:`.names`: what a name stands for (a Hub repository, a zoo entry, a path), never guessed;
- :mod:`.card`: the model card;
- :mod:`.mixin`: ``save_pretrained`` / ``from_pretrained`` / ``push_to_hub`` on every component.

:func:`occworlds.from_pretrained` loads a checkpoint of any kind.
"""

from .download import HUB_PREFIX, check_revision, hub_download, hub_snapshot, parse_hub_name
from .format import (
    FORMAT_VERSION,
    CheckpointError,
    CheckpointInfo,
    load_weights,
    read_checkpoint,
    requirement,
)
from .mixin import HubMixin, load_checkpoint
from .names import resolve
from .zoo import ZOO_ROOT, Zoo, ZooEntry, ZooError, default_zoo

__all__ = [
    "FORMAT_VERSION",
    "HUB_PREFIX",
    "ZOO_ROOT",
    "CheckpointError",
    "CheckpointInfo",
    "HubMixin",
    "Zoo",
    "ZooEntry",
    "ZooError",
    "check_revision",
    "default_zoo",
    "hub_download",
    "hub_snapshot",
    "load_checkpoint",
    "load_weights",
    "parse_hub_name",
    "read_checkpoint",
    "requirement",
    "resolve",
]
