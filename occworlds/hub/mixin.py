"""``save_pretrained``, ``from_pretrained`` and ``push_to_hub`` for world models and every registered
component, on ``huggingface_hub.ModelHubMixin``: a module saves as the format of :mod:`.format` and
loads back through the registries (never from import paths)."""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import torch
from huggingface_hub import HfApi, ModelHubMixin

from .._io import atomic_write
from ..config import build
from ..errors import WrongTypeError
from ..registry import kind_of
from .card import card_name, model_card
from .download import HUB_PREFIX, check_revision, hub_snapshot
from .format import RESERVED, CheckpointError, check_plugins, load_weights, read_checkpoint, write_checkpoint
from .names import DOWNLOAD_OPTIONS, resolve

__all__ = ["HubMixin", "load_checkpoint"]

M = TypeVar("M", bound="HubMixin")


class HubMixin(
    ModelHubMixin,
    library_name="occworlds",
    tags=["occupancy", "world-model", "autonomous-driving"],
    repo_url="https://github.com/occworlds/occworlds",
    docs_url="https://github.com/occworlds/occworlds/blob/main/docs/model-zoo.md",
):
    """``save_pretrained``, ``from_pretrained`` and ``push_to_hub`` for world models and every
    registered component (:class:`~occworlds.component.Component`), on huggingface_hub's mixin.

    ``Model.from_pretrained(name)`` loads a saved module of that class (a subclass of it is fine);
    :func:`occworlds.from_pretrained` loads whatever was saved.
    """

    def hub_kind(self) -> str:
        """The registry kind this module is saved as: the kind whose base class its class subclasses."""
        kind = kind_of(type(self))
        if kind is None:
            raise WrongTypeError(
                f"{type(self).__name__} is not a component of any registered kind; it cannot be saved."
            )
        return kind

    # -- save
    def save_pretrained(
        self,
        save_directory: str | Path,
        *,
        card: Mapping[str, Any] | None = None,
        dtype: torch.dtype | None = None,
        overwrite_card: bool = False,
        push_to_hub: bool = False,
        repo_id: str | None = None,
        **push_to_hub_kwargs: Any,
    ) -> Path:
        """Write config.json, model.safetensors, card.json (when `card` is given) and README.md (unless
        one exists and not `overwrite_card`) into `save_directory`, each atomically; other files stay.

        `card`: name, description, license, datasets, training_data, training, metrics. `dtype` (e.g.
        ``torch.float16``) stores floating-point tensors smaller; they load back into the module's dtype.
        With `push_to_hub`, the folder is then uploaded to `repo_id` (see :meth:`push_to_hub`).
        """
        folder = Path(save_directory)
        write_checkpoint(self, folder, dtype)
        if card is not None:
            text = json.dumps(dict(card), indent=2, sort_keys=True) + "\n"
            atomic_write(folder / "card.json", lambda tmp: tmp.write_text(text, encoding="utf-8"))
        readme = folder / "README.md"
        if overwrite_card or not readme.exists():
            text = str(model_card(read_checkpoint(folder), card_name(folder)))
            atomic_write(readme, lambda tmp: tmp.write_text(text, encoding="utf-8"))
        if push_to_hub:
            self.push_to_hub(repo_id or folder.name, card=card, **push_to_hub_kwargs)
        return folder

    def _save_pretrained(self, save_directory: Path) -> None:
        """huggingface_hub's hook: the weights and config.json (the mixin then writes a README)."""
        write_checkpoint(self, Path(save_directory))

    # -- load
    @classmethod
    def from_pretrained(cls: type[M], pretrained_model_name_or_path: str | Path, **kwargs: Any) -> M:
        """Load a saved module of this class (a subclass of it is fine), in eval mode; the arguments of
        :func:`occworlds.from_pretrained`. A checkpoint of another kind or class is refused."""
        return load_checkpoint(pretrained_model_name_or_path, cls, **kwargs)

    @classmethod
    def _from_pretrained(
        cls,
        *,
        model_id: str,
        revision: str | None,
        cache_dir: str | Path | None,
        force_download: bool,
        local_files_only: bool,
        token: str | bool | None,
        config: dict[str, Any] | None = None,
        map_location: str | torch.device = "cpu",
        dtype: torch.dtype | None = None,
        **model_kwargs: Any,
    ) -> Any:
        """huggingface_hub's hook, for ``ModelHubMixin.from_pretrained``: `model_id` is a local folder or a
        repo id. The mixin passes config.json's fields back as keyword arguments; those equal to the
        saved ones change nothing and are dropped, the rest are overrides."""
        path = Path(model_id)
        if not path.is_dir():
            download = {"cache_dir": cache_dir, "force_download": force_download, "local_files_only": local_files_only}
            path = hub_snapshot(model_id, revision, token=token, **download)
        saved = config or {}
        download_only = ("proxies", "resume_download")  # what older huggingface_hub versions also pass
        overrides = {
            k: v for k, v in model_kwargs.items() if k not in RESERVED + download_only and saved.get(k, object()) != v
        }
        return _load(path, cls, map_location=map_location, dtype=dtype, **overrides)

    # -- push
    def push_to_hub(
        self,
        repo_id: str,
        *,
        card: Mapping[str, Any] | None = None,
        revision: str | None = None,
        create_pr: bool = False,
        private: bool | None = None,
        token: str | None = None,
        commit_message: str = "Upload an occworlds model",
        overwrite_card: bool = False,
    ) -> str:
        """Save as :meth:`save_pretrained` does and upload to `repo_id` (created if needed) on the branch
        `revision` (default main), as a pull request with `create_pr`. An existing README on the Hub is
        kept unless `overwrite_card`. Returns the commit: pin it as ``hf-hub:repo@commit`` or in a zoo entry."""
        check_revision(revision)
        api = HfApi(token=token)
        api.create_repo(repo_id, private=private, exist_ok=True)
        keep_readme = not overwrite_card and api.file_exists(repo_id, "README.md", revision=revision)
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp) / "model"
            self.save_pretrained(folder, card=card)
            text = str(model_card(read_checkpoint(folder), f"{HUB_PREFIX}{repo_id}"))
            (folder / "README.md").write_text(text, encoding="utf-8")
            commit = api.upload_folder(
                repo_id=repo_id,
                folder_path=folder,
                commit_message=commit_message,
                revision=revision,
                create_pr=create_pr,
                ignore_patterns=["README.md"] if keep_readme else None,
            )
        return commit.oid


def load_checkpoint(
    name_or_path: str | Path,
    cls: type | None = None,
    *,
    map_location: str | torch.device = "cpu",
    dtype: torch.dtype | None = None,
    **kwargs: Any,
) -> Any:
    """Build the module a name or path stands for (:func:`~.names.resolve`), check that it is a `cls`,
    load its weights, in eval mode. Keyword arguments: those of :data:`~.names.DOWNLOAD_OPTIONS`, then
    config overrides. The kind's family must be imported (``occworlds.from_pretrained`` imports them all)."""
    download = {k: kwargs.pop(k) for k in DOWNLOAD_OPTIONS if k in kwargs}
    return _load(resolve(name_or_path, **download), cls, map_location=map_location, dtype=dtype, **kwargs)


def _load(
    path: Path,
    cls: type | None,
    *,
    map_location: str | torch.device = "cpu",
    dtype: torch.dtype | None = None,
    **overrides: Any,
) -> Any:
    info = read_checkpoint(path)
    expected = None if cls is None else kind_of(cls)
    if expected is not None and expected != info.kind:
        raise CheckpointError(
            f"{path} holds a {info.kind} ({info.config['type']!r}), not a {cls.__name__} (a {expected}): load it "
            "with occworlds.from_pretrained, which loads any kind.",
            path=path,
        )
    check_plugins(info, path)
    module = build(info.kind, info.config, **overrides)
    if cls is not None and not isinstance(module, cls):
        raise CheckpointError(
            f"{path} holds a {info.kind} ({info.config['type']!r}, a {type(module).__name__}), not a "
            f"{cls.__name__}: load it with occworlds.from_pretrained or {type(module).__name__}.from_pretrained.",
            path=path,
        )
    if info.occupancy is not None:
        module.occupancy = info.occupancy
    load_weights(module, path / "model.safetensors" if path.is_dir() else path)
    return module.to(device=map_location, dtype=dtype).eval()
