"""Pretrained models on disk and on the Hugging Face Hub, on ``huggingface_hub.ModelHubMixin``.

A saved model is a folder::

    config.json          the config: the model's own fields at the top (``type``, ``preset``, ``tokenizer``,
                         ``forecaster``, ...), plus ``occupancy`` (the grid, voxels and classes it expects)
                         and ``occworlds`` (the kind of module, the format version, the library version)
    model.safetensors    the state dict; its header repeats config.json, so the file alone loads too
    card.json            the card's facts as data, when given: name, description, licence, datasets,
                         training provenance, metrics
    README.md            the model card (``huggingface_hub.ModelCard``), kept if it exists unless asked

Saving writes and replaces only these files, each atomically, and never removes others: saving into a
run folder leaves its checkpoints alone. Loading rebuilds the module from config.json through the
registries (never from import paths), checks config.json against the weights' header (one source of
truth: a folder holding parts of two saves is refused), and loads the weights strictly: a missing or
unexpected key is an error that lists them. Nothing is ever unpickled.

Names are never guessed (:func:`resolve`): ``hf-hub:org/name[@revision]`` is a Hub repository, a zoo
name (``architecture.tag``, ``occworlds zoo list``) a catalogue entry, and anything else a local file
or folder, which must exist.
"""

from __future__ import annotations

import json
import re
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
from huggingface_hub import HfApi, ModelCard, ModelCardData, ModelHubMixin, hf_hub_download
from huggingface_hub.errors import (
    EntryNotFoundError,
    GatedRepoError,
    LocalEntryNotFoundError,
    RepositoryNotFoundError,
    RevisionNotFoundError,
)
from packaging.version import InvalidVersion, Version
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from ._io import atomic_write, save_safetensors
from ._utils import did_you_mean, printable, shell_command
from ._version import __version__
from .cards import CITATION, eval_results, results_markdown
from .config import build
from .contract import OccupancySpec
from .registry import UnknownComponentError, entry_of, list_components, service

__all__ = [
    "FORMAT_VERSION",
    "HUB_PREFIX",
    "CheckpointError",
    "CheckpointInfo",
    "HubMixin",
    "from_pretrained",
    "hub_download",
    "load_weights",
    "read_checkpoint",
    "resolve",
    "save_pretrained",
]

FORMAT_VERSION = 3  # 3: typed quantizer specs and the providers of the parts
HUB_PREFIX = "hf-hub:"
CONFIG_KEY = "occworlds.config"  # the safetensors header entry that repeats config.json
RESERVED = ("occworlds", "occupancy")  # config.json's keys beside the config's own fields
SPDX = re.compile(r"^[a-z0-9][a-z0-9.\-]*$")  # a licence id the Hub knows (apache-2.0, mit, cc-by-4.0, ...)
CARD_TEMPLATE = (Path(__file__).parent / "model_card.md").read_text(encoding="utf-8")


M = TypeVar("M", bound="HubMixin")


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded as asked: corrupt, another architecture, a newer format..."""


@dataclass(frozen=True)
class CheckpointInfo:
    """What a saved model says of itself, read without building it."""

    kind: str  # the registry kind: model, tokenizer, mixer, forecaster
    config: dict[str, Any]  # the config, with its registered ``type``
    occupancy: OccupancySpec | None  # the occupancy it expects (tokenizers and models)
    card: dict[str, Any]  # card.json's facts ({} when there are none)
    format_version: int
    library_version: str
    components: tuple[dict[str, Any], ...] = ()  # each registered part: kind, type, distribution, version

    @property
    def plugins(self) -> list[dict[str, Any]]:
        """The installed distributions besides occworlds that provided parts, one entry each."""
        seen: dict[str, dict[str, Any]] = {}
        for part in self.components:
            if part.get("distribution") not in (None, "occworlds"):
                seen.setdefault(part["distribution"], part)
        return list(seen.values())


# ---- files --------------------------------------------------------------------------------------
def _components(module: torch.nn.Module) -> list[dict[str, Any]]:
    """Every registered part of `module` (itself included), once each, with the package that provides it."""
    parts: dict[tuple[str, str], dict[str, Any]] = {}
    for sub in module.modules():
        try:
            entry = entry_of(type(sub))
        except UnknownComponentError:  # containers and layers, or a world model: not registered parts
            continue
        parts.setdefault(
            (entry.kind, entry.name),
            {"kind": entry.kind, "type": entry.name, "distribution": entry.distribution, "version": entry.version},
        )
    return list(parts.values())


def _config_document(module: HubMixin) -> dict[str, Any]:
    """config.json's content for `module`: its config, occupancy spec, format and the providers of its parts."""
    kind, config = module.hub_kind(), module.config
    clash = sorted(set(config) & set(RESERVED))
    if clash:  # pragma: no cover - a component with such a field is a bug in the component
        raise TypeError(f"{type(module).__name__}'s config has fields {clash}, which config.json reserves.")
    occupancy = getattr(module, "occupancy", None)
    return {
        **config,
        "occupancy": None if occupancy is None else occupancy.to_dict(),
        "occworlds": {
            "kind": kind,
            "format_version": FORMAT_VERSION,
            "library_version": __version__,
            "components": _components(module),
        },
    }


def _write_checkpoint(module: HubMixin, folder: Path, dtype: torch.dtype | None = None) -> None:
    """model.safetensors, then config.json, each written atomically. Interrupted in between, the folder
    holds a new header and an old config.json, which loading refuses rather than mixes."""
    text = json.dumps(_config_document(module), indent=2, sort_keys=True)
    state = {k: v.detach().contiguous().cpu() for k, v in module.state_dict().items()}
    if dtype is not None:
        state = {k: v.to(dtype) if v.is_floating_point() else v for k, v in state.items()}
    metadata = {"format": "pt", CONFIG_KEY: text}
    atomic_write(folder / "model.safetensors", lambda tmp: save_safetensors(state, tmp, metadata))
    atomic_write(folder / "config.json", lambda tmp: tmp.write_text(text + "\n", encoding="utf-8"))


def _parse(text: str, what: str) -> dict[str, Any]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise CheckpointError(
            f"{what} is not valid JSON ({error}); the file is damaged, save or download it again."
        ) from error
    if not isinstance(data, dict):
        raise CheckpointError(f"{what} is not an occworlds checkpoint's (it holds a {type(data).__name__}).")
    return data


def _header(weights: Path) -> dict[str, Any] | None:
    try:
        with safe_open(str(weights), "pt") as f:
            raw = (f.metadata() or {}).get(CONFIG_KEY)
    except (SafetensorError, OSError) as error:
        raise CheckpointError(f"{weights} is corrupt or truncated ({error}). Download or save it again.") from error
    return None if raw is None else _parse(raw, f"{weights}: the occworlds config in its metadata")


def _info(document: dict[str, Any], source: Path, card: dict[str, Any]) -> CheckpointInfo:
    """The checkpoint described by a config document, in this format or the first one."""
    if document.get("format") == "occworlds":  # format 1: {"format", "kind", "config", "card", ...}
        meta, config, occupancy = document, document.get("config"), None
        card = card or document.get("card", {})
    else:
        meta = document.get("occworlds")
        if not isinstance(meta, dict):
            raise CheckpointError(
                f"{source} is not an occworlds checkpoint (no 'occworlds' entry naming its kind and format)."
            )
        config = {k: v for k, v in document.items() if k not in RESERVED}
        occupancy = document.get("occupancy")
    if meta.get("format_version", 0) > FORMAT_VERSION:
        raise CheckpointError(
            f"{source} was saved in format version {meta['format_version']}, newer than this occworlds "
            f"({__version__}) reads ({FORMAT_VERSION}). Upgrade: pip install -U occworlds."
        )
    if not isinstance(meta.get("kind"), str) or not isinstance(config, dict) or "type" not in config:
        raise CheckpointError(
            f"{source}: its occworlds metadata lacks a kind or a config with a 'type'; the file is damaged or "
            "was edited by hand: save it again with save_pretrained."
        )
    try:
        spec = None if occupancy is None else OccupancySpec.from_dict(occupancy)
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{source}: its occupancy spec is invalid ({error}).") from error
    components = meta.get("components", [])
    if not isinstance(components, list) or not all(
        isinstance(c, dict) and isinstance(c.get("kind"), str) and isinstance(c.get("type"), str) for c in components
    ):
        raise CheckpointError(
            f"{source}: its list of components is damaged (each must name a kind and a type); save or download it "
            "again."
        )
    return CheckpointInfo(
        kind=meta["kind"],
        config=config,
        occupancy=spec,
        card=card,
        format_version=meta.get("format_version", 1),
        library_version=meta.get("library_version", "?"),
        components=tuple(components),
    )


def read_checkpoint(path: str | Path) -> CheckpointInfo:
    """What a saved folder, or a lone ``.safetensors`` file of one, holds: from config.json checked
    against the weights' header, or from the header alone."""
    path = Path(path)
    if not path.is_dir():
        document = _header(path)
        if document is None:
            raise CheckpointError(f"{path} carries no occworlds config in its header; pass its folder instead.")
        return _info(document, path, {})
    config_path, weights = path / "config.json", path / "model.safetensors"
    if not config_path.is_file():
        raise CheckpointError(f"{path} has no config.json: not an occworlds model folder.")
    document = _parse(config_path.read_text(encoding="utf-8"), str(config_path))
    header = _header(weights) if weights.is_file() else None
    if header is not None and header != document:
        raise CheckpointError(
            f"{config_path} and the header of {weights.name} describe different models: the folder holds parts "
            "of two saves (one was interrupted or a file was copied over). Save or download it again."
        )
    card_path = path / "card.json"
    card = _parse(card_path.read_text(encoding="utf-8"), str(card_path)) if card_path.is_file() else {}
    return _info(document, config_path, card)


def load_weights(model: torch.nn.Module, weights: str | Path | Mapping[str, torch.Tensor], *, source: str = "") -> None:
    """Load a state dict, or a safetensors file of one, into `model` strictly; errors list the keys
    that do not fit. `source` names a given state dict in errors."""
    if isinstance(weights, Mapping):
        state, source = dict(weights), source or "the state dict"
    else:
        source = str(weights)
        try:
            state = load_file(source)
        except (SafetensorError, OSError, ValueError) as error:
            raise CheckpointError(f"{source} is corrupt or truncated ({error}). Download or save it again.") from error
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(state) & set(expected) if state[k].shape != expected[k].shape)
    if missing or unexpected or wrong:
        parts = []
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("with another shape", wrong)):
            if keys:
                parts.append(f"{len(keys)} {label}: {', '.join(keys[:8])}{' ...' if len(keys) > 8 else ''}")
        raise CheckpointError(f"{source} does not fit this architecture: {'; '.join(parts)}.")
    model.load_state_dict(state, strict=True)


# ---- names --------------------------------------------------------------------------------------
# A branch, tag or commit as git and the Hub allow, and nothing that could lead out of a cache folder:
# components of letters, digits, '.', '_' and '-' starting with a letter or digit, joined by single '/'
# (refs/pr/1); no '..', no leading '/' or '-', no backslash, no control character.
REVISION = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*(/[A-Za-z0-9][A-Za-z0-9._-]*)*")
REPO_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*")
DISTRIBUTION = re.compile(r"[A-Za-z0-9]([A-Za-z0-9._-]*[A-Za-z0-9])?")  # PEP 508's name


def check_revision(revision: str | None) -> str | None:
    """`revision` if it is a branch, tag or commit the Hub allows (or None); otherwise a ``ValueError``
    before anything is asked of the Hub or written to the cache (``..`` in a revision would lead the
    cache's ref file out of its folder)."""
    if revision is None:
        return None
    if not isinstance(revision, str) or not REVISION.fullmatch(revision) or ".." in revision or len(revision) > 255:
        raise ValueError(
            f"The revision {printable(repr(revision))} is not a branch, tag or commit: use a name of letters, digits, "
            "'.', '_', '-' and '/' without '..' (main, v1.0, refs/pr/1) or a 40-character commit hash."
        )
    if revision.endswith((".lock", ".")):
        raise ValueError(f"The revision {revision!r} cannot be a git ref (it ends in '.lock' or '.').")
    return revision


def hub_download(
    repo_id: str,
    filename: str,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    force_download: bool = False,
    local_files_only: bool = False,
    token: str | bool | None = None,
) -> Path:
    """One file of a Hugging Face repo, from the local cache when it is there (with a pinned 40-hex
    revision, without any network call), else downloaded. Errors say what is missing and what to do."""
    check_revision(revision)
    where = f"{repo_id}@{revision or 'main'}/{filename}"
    try:
        path = hf_hub_download(
            repo_id,
            filename,
            revision=revision,
            cache_dir=cache_dir,
            force_download=force_download,
            local_files_only=local_files_only,
            token=token,
            library_name="occworlds",
            library_version=__version__,
        )
    except LocalEntryNotFoundError as error:  # offline (HF_HUB_OFFLINE=1, local_files_only or no network)
        raise CheckpointError(
            f"{where} is not in the Hugging Face cache and the Hub cannot be reached. On a machine with a "
            f"network run `{shell_command('hf', 'download', repo_id, filename, '--revision', revision or 'main')}` "
            "(or `occworlds zoo download NAME`) and copy its cache folder (~/.cache/huggingface/hub) here, or "
            "point HF_HUB_CACHE at a cache that has it."
        ) from error
    except RevisionNotFoundError as error:
        raise CheckpointError(f"{repo_id} has no revision {revision!r}; check the commit on the Hub.") from error
    except (RepositoryNotFoundError, GatedRepoError) as error:
        raise CheckpointError(
            f"The Hub repository {repo_id} does not exist or needs access (log in with `hf auth login`)."
        ) from error
    except EntryNotFoundError as error:
        raise CheckpointError(f"{where} does not exist: is it an occworlds model repository?") from error
    return Path(path)


def hub_snapshot(repo_id: str, revision: str | None, weights: Path | None = None, **download: Any) -> Path:
    """The cached snapshot folder of an occworlds repository: its weights (unless already fetched and
    verified) and its config.json. A repository of weights alone loads from their header."""
    weights = weights or hub_download(repo_id, "model.safetensors", revision=revision, **download)
    try:
        hub_download(repo_id, "config.json", revision=revision, **download)
    except CheckpointError:
        return weights
    return weights.parent


def parse_hub_name(name: str) -> tuple[str, str | None]:
    """``hf-hub:org/name[@revision]`` -> (repo id, revision or None)."""
    body = name[len(HUB_PREFIX) :]
    repo_id, _, revision = body.partition("@")
    if not REPO_ID.fullmatch(repo_id):
        raise ValueError(
            f"{printable(repr(name))} is not a Hub name: write hf-hub:org/name or hf-hub:org/name@revision (org and "
            "name of letters, digits, '.', '_' and '-')."
        )
    return repo_id, check_revision(revision or None)


def resolve(
    name_or_path: str | Path,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    force_download: bool = False,
    local_files_only: bool = False,
    token: str | bool | None = None,
) -> Path:
    """The local folder (or lone weights file) a name stands for, downloading it if needed.

    ``hf-hub:org/name[@revision]`` (or `revision`): a Hub repository, from the cache when it is there.
    A zoo name (``occworlds zoo list``): its pinned weights, their sha256 checked. Anything else: a local
    file or folder, which must exist; nothing is guessed.
    """
    download = {"cache_dir": cache_dir, "force_download": force_download, "local_files_only": local_files_only}
    name = str(name_or_path)
    if isinstance(name_or_path, str) and name.startswith(HUB_PREFIX):
        repo_id, pinned = parse_hub_name(name)
        check_revision(revision)
        if pinned and revision and pinned != revision:
            raise ValueError(f"{name!r} pins revision {pinned!r} but revision={revision!r} was passed: give one.")
        return hub_snapshot(repo_id, pinned or revision, token=token, **download)
    catalogue = service("zoo")()  # one layer up: the zoo's names
    if isinstance(name_or_path, str) and name in catalogue:
        if revision is not None:
            raise ValueError(f"The zoo pins {name}'s revision; to load another, name it as hf-hub:org/name@revision.")
        return catalogue.resolve(name, token=token, **download)
    path = Path(name_or_path).expanduser()
    if path.exists():
        return path
    message = f"No such file or folder: {path}."
    if isinstance(name_or_path, str) and "/" not in name:
        message += f" Nor is it a zoo name (occworlds zoo list).{did_you_mean(name, catalogue.names())}"
    elif isinstance(name_or_path, str) and name.count("/") == 1 and not name.startswith((".", "/", "~")):
        message += f" A Hugging Face repository is written {HUB_PREFIX}{name}."
    raise FileNotFoundError(message)


# ---- cards --------------------------------------------------------------------------------------
def _licence(text: str) -> dict[str, str]:
    """The card's licence fields: an SPDX-like id as it is, any other text as ``other`` with a slug."""
    if SPDX.match(text):
        return {"license": text}
    slug = re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")[:48].strip("-") or "custom"
    return {"license": "other", "license_name": slug}


def model_card(info: CheckpointInfo, load_name: str) -> ModelCard:
    """The Hub model card of a checkpoint; its usage snippet loads it as `load_name`."""
    card = info.card
    name = card.get("name") or info.config.get("preset") or info.config["type"]
    datasets = list(card.get("datasets", []))
    results = card.get("results", [])
    licence = card.get("license", "apache-2.0")
    data = ModelCardData(
        library_name="occworlds",
        tags=["occupancy", "world-model", "autonomous-driving", "occworlds", info.kind],
        datasets=datasets or None,
        model_name=name,
        eval_results=eval_results(results) or None,
        **_licence(licence),
    )
    return ModelCard.from_template(
        card_data=data,
        template_str=CARD_TEMPLATE,
        name=name,
        title=card.get("title") or name,
        description=card.get("description", f"An occworlds {info.kind}."),
        load_name=load_name,
        kind=info.kind,
        architecture=info.config["type"],
        preset=info.config.get("preset"),
        occupancy=info.occupancy,
        library_version=info.library_version,
        format_version=info.format_version,
        licence=licence,
        training_data=card.get("training_data"),
        training={k: v for k, v in card.get("training", {}).items() if not isinstance(v, dict)},
        results=results_markdown(results, name),
        limitations=card.get("limitations", []),
        citation=CITATION,
        components=info.components,
        plugins=info.plugins,
    )


# ---- the mixin ----------------------------------------------------------------------------------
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
        """The registry kind this module is saved as: that of its class's registry entry."""
        return entry_of(type(self)).kind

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
        _write_checkpoint(self, folder, dtype)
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
        _write_checkpoint(self, Path(save_directory))

    # -- load
    @classmethod
    def from_pretrained(cls: type[M], pretrained_model_name_or_path: str | Path, **kwargs: Any) -> M:
        """Load a saved module of this class (a subclass of it is fine), in eval mode; the arguments of
        :func:`occworlds.from_pretrained`. A checkpoint of another kind or class is refused."""
        return _load_named(pretrained_model_name_or_path, cls, **kwargs)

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


def card_name(folder: Path) -> str:
    """How a card's usage snippet names a saved folder: its zoo name when it is a bundled entry."""
    catalogue = service("zoo")()
    for entry in catalogue.entries.values():
        if entry.status == "bundled" and (catalogue.root / entry.path).resolve() == folder.resolve():
            return entry.name
    return str(folder)


def _load(
    path: Path,
    cls: type | None,
    *,
    map_location: str | torch.device = "cpu",
    dtype: torch.dtype | None = None,
    **overrides: Any,
) -> Any:
    """Build the module a resolved folder or file describes, check it is a `cls`, load its weights."""
    info = read_checkpoint(path)
    _check_plugins(info, path)
    module = build(info.kind, info.config, **overrides)
    if cls is not None and not isinstance(module, cls):
        raise CheckpointError(
            f"{path} holds a {info.kind} ({info.config['type']!r}, a {type(module).__name__}), not a "
            f"{cls.__name__}: load it with occworlds.from_pretrained or {type(module).__name__}.from_pretrained."
        )
    if info.occupancy is not None:
        module.occupancy = info.occupancy
    load_weights(module, path / "model.safetensors" if path.is_dir() else path)
    return module.to(device=map_location, dtype=dtype).eval()


def _check_plugins(info: CheckpointInfo, path: Path) -> None:
    """Name the packages to install when a checkpoint's parts come from plugins that are not here."""
    missing = [p for p in info.components if p["type"] not in list_components(p["kind"])]
    if not missing:
        return
    parts = ", ".join(
        f"{p['kind']} {printable(repr(p['type']))} ({printable(str(p.get('distribution') or 'local code'))})"
        for p in missing
    )
    named = [p for p in missing if p.get("distribution")]
    requirements = sorted({requirement(p["distribution"], p.get("version")) for p in named} - {None})
    if len(requirements) < len({p["distribution"] for p in named}):  # a name from the file is not a package's
        advice = "Some of the packages it names are not valid package names: install the plugins by hand"
    elif requirements:
        advice = f"Install them: {shell_command('pip', 'install', *requirements)}"
    else:
        advice = "Register them before loading"
    raise CheckpointError(f"{path} needs parts that are not registered here: {parts}. {advice}, then load it again.")


def requirement(distribution: object, version: object) -> str | None:
    """``name>=version`` for pip, or None unless `distribution` is a package name and `version` a version
    as the packaging standards write them (PEP 508, PEP 440): names read from a checkpoint are printed
    for a person to paste, and must not carry anything else."""
    if not isinstance(distribution, str) or not DISTRIBUTION.fullmatch(distribution):
        return None
    try:
        return f"{distribution}>={Version(str(version))}" if version else distribution
    except InvalidVersion:
        return None


DOWNLOAD_OPTIONS = ("revision", "cache_dir", "force_download", "local_files_only", "token")  # resolve()'s


def _load_named(
    name_or_path: str | Path,
    cls: type | None,
    *,
    map_location: str | torch.device = "cpu",
    dtype: torch.dtype | None = None,
    **kwargs: Any,
) -> Any:
    download = {k: kwargs.pop(k) for k in DOWNLOAD_OPTIONS if k in kwargs}
    return _load(resolve(name_or_path, **download), cls, map_location=map_location, dtype=dtype, **kwargs)


def from_pretrained(name_or_path: str | Path, **kwargs: Any) -> Any:
    """Load whatever a checkpoint holds (a world model, a tokenizer, any registered component), in eval mode.

    `name_or_path`: a local folder or ``.safetensors`` file, a zoo name (``occworlds zoo list``, sha256
    checked) or ``hf-hub:org/name[@revision]`` (:func:`resolve`). Keyword arguments: ``revision``,
    ``cache_dir``, ``force_download``, ``local_files_only`` and ``token`` for the download;
    ``map_location`` and ``dtype`` to place the module; any other is a config override, for fields that
    leave the weights' shapes alone (validated like any config).
    """
    return _load_named(name_or_path, None, **kwargs)


def save_pretrained(module: HubMixin, folder: str | Path, **kwargs: Any) -> Path:
    """``module.save_pretrained(folder, ...)`` for any world model or registered component."""
    if not isinstance(module, HubMixin):
        raise TypeError(f"save_pretrained saves a WorldModel or a registered component, got {type(module).__name__}.")
    return module.save_pretrained(folder, **kwargs)
